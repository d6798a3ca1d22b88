"""The board's serial line settings (9600 7E1, no flow control, DTR on) and opening a pyserial URL."""

from __future__ import annotations

import sys
from dataclasses import dataclass, fields

import serial

from ferhal.errors import ConfigError, DriverError
from ferhal.serial_hints import serial_hint

if sys.platform != "win32":
    import termios

    # tcsetattr's own error (not an OSError): e.g. a Linux pty refusing 7E1 when nothing else changes
    _TERMIOS_ERRORS: tuple[type[BaseException], ...] = (termios.error,)
else:  # pragma: no cover
    _TERMIOS_ERRORS = ()

_PARITIES = {"N": serial.PARITY_NONE, "E": serial.PARITY_EVEN, "O": serial.PARITY_ODD,
             "M": serial.PARITY_MARK, "S": serial.PARITY_SPACE}


@dataclass(frozen=True)
class LineSettings:
    """How the host drives the line; defaults are the classic face board's (docs/HARDWARE.md §2)."""

    baudrate: int = 9600
    bytesize: int = 7
    parity: str = "E"
    stopbits: float = 1
    rtscts: bool = False
    xonxoff: bool = False
    dtr: bool = True
    #: seconds a write may block before the device counts as gone
    write_timeout: float = 1.0
    #: seconds between two command writes (the reference module's 1 ms)
    gap: float = 0.001
    #: wait for each command to leave the UART (tcdrain) before the gap, so the gap is silence on
    #: the wire; off by default like the reference module (and tcdrain has no timeout of its own)
    drain: bool = False
    #: seconds the watcher's read waits, i.e. how soon a silent device loss is noticed
    poll: float = 0.2

    def __post_init__(self) -> None:
        if not isinstance(self.baudrate, int) or isinstance(self.baudrate, bool) or self.baudrate <= 0:
            raise ConfigError(
                f"baudrate = {self.baudrate!r}: must be a positive integer (the board uses 9600)"
            )
        if self.bytesize not in (5, 6, 7, 8):
            raise ConfigError(f"bytesize = {self.bytesize!r}: must be 5, 6, 7 or 8 (the board uses 7)")
        if self.parity not in _PARITIES:
            raise ConfigError(f"parity = {self.parity!r}: must be one of N, E, O, M, S (the board uses E)")
        if self.stopbits not in (1, 1.5, 2):
            raise ConfigError(f"stopbits = {self.stopbits!r}: must be 1, 1.5 or 2 (the board uses 1)")
        for name in ("write_timeout", "poll"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or value <= 0:
                raise ConfigError(f"{name} = {value!r}: must be a positive number of seconds")
        if not isinstance(self.gap, int | float) or not 0 <= self.gap <= 1:
            raise ConfigError(f"gap = {self.gap!r}: must be 0..1 seconds (the reference uses 0.001)")

    @property
    def label(self) -> str:
        """e.g. ``9600 7E1``."""
        stop = f"{self.stopbits:g}"
        return f"{self.baudrate} {self.bytesize}{self.parity}{stop}"

    @property
    def bits_per_byte(self) -> int:
        """Bits on the wire per byte: start + data + parity + stop (10 for 7E1)."""
        return 1 + self.bytesize + (0 if self.parity == "N" else 1) + int(round(self.stopbits))

    @classmethod
    def field_names(cls) -> set[str]:
        """The option names LineSettings accepts."""
        return {f.name for f in fields(cls)}


def open_serial(url: str, settings: LineSettings) -> serial.SerialBase:
    """Open ``url`` (a pyserial URL or device path) with ``settings``; DriverError naming the port if not."""
    try:
        port = serial.serial_for_url(
            url,
            do_not_open=True,
            baudrate=settings.baudrate,
            bytesize=settings.bytesize,
            parity=_PARITIES[settings.parity],
            stopbits=settings.stopbits,
            rtscts=settings.rtscts,
            xonxoff=settings.xonxoff,
            dsrdtr=False,
            timeout=settings.poll,
            write_timeout=settings.write_timeout,
        )
        port.dtr = settings.dtr
        port.open()
    except _TERMIOS_ERRORS as exc:
        raise DriverError(
            f"serial port {url}: the tty refused {settings.label} ({exc.args[-1]}): a pseudo-terminal "
            "cannot take 7 data bits or parity, and refuses the request when nothing else changes"
        ) from exc
    except ValueError as exc:  # pyserial's word for a setting or URL it cannot take: permanent
        raise ConfigError(f"serial port {url}: cannot open with {settings.label}: {exc}") from exc
    except (serial.SerialException, OSError) as exc:
        raise DriverError(
            f"serial port {url}: cannot open with {settings.label}: {_strip_errno(exc)}; "
            f"{serial_hint(url, exc, 'icub-face')}"
        ) from exc
    return port


def _strip_errno(exc: BaseException) -> str:
    """pyserial's text without its ``[Errno N]`` prefixes, which say nothing to a reader."""
    import re

    return re.sub(r"\[Errno \d+\] ", "", str(exc))
