"""Protocol v1 messages over CAN and CAN FD (docs/PROTOCOL.md §3): one message per ISO-TP transfer.

python-can provides the bus and can-isotp the ISO 15765-2 transport; both are imported when a
link is opened, so ``ferhal.protocol`` itself needs neither (install them with ``ferhal[can]``).
"""

from __future__ import annotations

import logging
import threading
from collections import Counter
from dataclasses import dataclass
from typing import Any

from .codec import decode, encode
from .errors import ProtocolError
from .messages import Message

log = logging.getLogger(__name__)

#: The largest ISO-TP payload with a 12-bit length (classic first frames); FD links default higher.
ISOTP_CLASSIC_MAX = 4095
FD_DEFAULT_MAX = 65535

_EXTRA_HINT = "install the CAN extra: pip install 'ferhal[can]' (python-can and can-isotp)"


def _imports() -> tuple[Any, Any]:
    """python-can and can-isotp, or an ImportError that names the extra to install."""
    try:
        import can
        import isotp
    except ImportError as exc:
        raise ImportError(f"ferhal.protocol.can needs {exc.name or 'python-can/can-isotp'}: {_EXTRA_HINT}") from exc
    return can, isotp


@dataclass(frozen=True, kw_only=True)
class CanConfig:
    """How a link sits on the bus: arbitration IDs, frame format and transfer limits."""

    rx_id: int = 0x7E8
    tx_id: int = 0x7E0
    extended_id: bool = False  # 29-bit arbitration IDs
    fd: bool = False  # CAN FD frames (64 data bytes) instead of classic (8)
    bitrate_switch: bool = False  # FD only: data phase at the higher bit rate
    max_message_size: int | None = None  # receive limit; default 4095 classic, 65535 FD
    stmin: int = 0  # ISO-TP separation time we ask of the sender (ms, 0..127)
    blocksize: int = 0  # ISO-TP block size we grant (0: no further flow control)

    def __post_init__(self) -> None:
        limit = (1 << 29) - 1 if self.extended_id else 0x7FF
        for name in ("rx_id", "tx_id"):
            v = getattr(self, name)
            if not isinstance(v, int) or not 0 <= v <= limit:
                bits = 29 if self.extended_id else 11
                raise ProtocolError(f"{name} = {v!r}: must be a {bits}-bit arbitration ID (0..0x{limit:X})")
        if self.rx_id == self.tx_id:
            raise ProtocolError(f"rx_id = tx_id = 0x{self.rx_id:X}: a link needs two different IDs")
        if self.bitrate_switch and not self.fd:
            raise ProtocolError("bitrate_switch = True: only meaningful with fd = True")

    @property
    def max_size(self) -> int:
        """The receive limit in bytes."""
        if self.max_message_size is not None:
            return self.max_message_size
        return FD_DEFAULT_MAX if self.fd else ISOTP_CLASSIC_MAX

    def peer(self) -> CanConfig:
        """The configuration of the other end (rx and tx swapped)."""
        return CanConfig(
            rx_id=self.tx_id, tx_id=self.rx_id, extended_id=self.extended_id, fd=self.fd,
            bitrate_switch=self.bitrate_switch, max_message_size=self.max_message_size,
            stmin=self.stmin, blocksize=self.blocksize,
        )


class CanLink:
    """A protocol v1 link over one ISO-TP address pair on a python-can bus.

    ``send(msg)`` blocks until the transfer is done (or raises on timeout); ``recv(timeout)``
    returns the next message that decodes, counting the ones that do not in ``errors``.
    Pass ``bus`` to share an open python-can bus, or ``interface``/``channel`` to open one.
    """

    def __init__(
        self,
        config: CanConfig | None = None,
        *,
        bus: Any = None,
        interface: str = "virtual",
        channel: str = "ch0",
        bus_kwargs: dict[str, Any] | None = None,
        send_timeout: float = 5.0,
    ) -> None:
        can, isotp = _imports()
        self.config = cfg = config or CanConfig()
        self.send_timeout = send_timeout
        self.errors: Counter[str] = Counter()
        self.sent = 0
        self.received = 0
        self._lock = threading.Lock()
        self._owns_bus = bus is None
        if bus is None:
            kw = dict(bus_kwargs or {})
            if cfg.fd:
                kw.setdefault("fd", True)
            try:
                bus = can.Bus(interface=interface, channel=channel, **kw)
            except (can.CanError, OSError, ValueError, ImportError) as exc:
                raise ProtocolError(f"cannot open CAN interface {interface!r} channel {channel!r}: {exc}") from exc
        self.bus = bus
        mode = isotp.AddressingMode.Normal_29bits if cfg.extended_id else isotp.AddressingMode.Normal_11bits
        address = isotp.Address(mode, rxid=cfg.rx_id, txid=cfg.tx_id)
        params = {
            "tx_data_length": 64 if cfg.fd else 8,
            "can_fd": cfg.fd,
            "bitrate_switch": cfg.bitrate_switch,
            "max_frame_size": cfg.max_size,
            "stmin": cfg.stmin,
            "blocksize": cfg.blocksize,
            "blocking_send": True,
            "tx_padding": 0xCC,
        }
        self._notifier = can.Notifier(bus, [], timeout=0.05)
        self._stack = isotp.NotifierBasedCanStack(
            bus, self._notifier, address=address, params=params, error_handler=self._on_isotp_error
        )
        self._stack.start()
        self._closed = False

    # ------------------------------------------------------------------ sending

    def send(self, msg: Message, timeout: float | None = None) -> None:
        """Encode ``msg`` and send it as one ISO-TP transfer; ProtocolError if it cannot go."""
        self.send_bytes(encode(msg), timeout)

    def send_bytes(self, data: bytes, timeout: float | None = None) -> None:
        """Send already-encoded message bytes (or any payload, for tests) as one transfer."""
        if self._closed:
            raise ProtocolError("CAN link is closed")
        _, isotp = _imports()
        with self._lock:
            try:
                self._stack.send(bytes(data), send_timeout=self.send_timeout if timeout is None else timeout)
            except isotp.BlockingSendFailure as exc:
                raise ProtocolError(f"ISO-TP send of {len(data)} bytes failed: {exc}") from exc
            except ValueError as exc:
                raise ProtocolError(f"ISO-TP cannot send {len(data)} bytes: {exc}") from exc
        self.sent += 1

    # ------------------------------------------------------------------ receiving

    def recv(self, timeout: float | None = None) -> Message | None:
        """The next message that decodes, or None after ``timeout`` seconds (None: wait forever)."""
        import time

        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._closed:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            data = self._stack.recv(block=True, timeout=left if left is not None else 0.5)
            if data is None:
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                continue
            try:
                msg = decode(bytes(data))
            except ProtocolError as exc:
                self.errors["decode"] += 1
                log.warning("CAN 0x%X: dropped a %d-byte payload: %s", self.config.rx_id, len(data), exc)
                continue
            self.received += 1
            return msg
        return None

    def recv_bytes(self, timeout: float | None = None) -> bytes | None:
        """The next ISO-TP payload as bytes, undecoded, or None after ``timeout``."""
        data = self._stack.recv(block=True, timeout=timeout)
        return None if data is None else bytes(data)

    @property
    def dropped(self) -> int:
        """Payloads and transfers lost for any reason (undecodable, ISO-TP errors)."""
        return sum(self.errors.values())

    def _on_isotp_error(self, error: Exception) -> None:
        self.errors[f"isotp:{type(error).__name__}"] += 1
        log.warning("CAN 0x%X: ISO-TP error: %s", self.config.rx_id, error)

    # ------------------------------------------------------------------ lifecycle

    def close(self) -> None:
        """Stop the transport and, if this link opened the bus, shut it down."""
        if self._closed:
            return
        self._closed = True
        try:
            self._stack.stop()
        finally:
            self._notifier.stop(timeout=1.0)
            if self._owns_bus:
                self.bus.shutdown()

    def __enter__(self) -> CanLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
