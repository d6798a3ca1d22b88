"""One-line explanations of a serial port that will not open: the likely causes, and what to try."""

from __future__ import annotations

import errno


def _errno(exc: BaseException) -> int | None:
    """The OS error number behind ``exc`` (pyserial keeps it on its SerialException, or in the text)."""
    for e in (exc, exc.__cause__, exc.__context__):
        code = getattr(e, "errno", None)
        if isinstance(code, int):
            return code
    text = str(exc)
    for code, marker in ((errno.ENOENT, "No such file"), (errno.EACCES, "Permission denied"),
                         (errno.EBUSY, "Device or resource busy")):
        if marker in text:
            return code
    return None


def serial_hint(port: str, exc: BaseException, mock: str) -> str:
    """What to check when ``port`` cannot be opened, for the error ``exc``; ``mock`` names the
    ``ferhal-mock`` board to test with (``icub-face``, ``led-board``)."""
    code = _errno(exc)
    test = f"to test without hardware, run `ferhal-mock {mock}` and pass the pty path it prints"
    if code == errno.EACCES:
        return (f"permission denied: your user must be in the `dialout` group "
                f"(sudo usermod -aG dialout $USER, then log in again); {test}")
    if code == errno.EBUSY:
        return f"the port is busy: another program has {port} open; {test}"
    if code in (errno.ENOENT, errno.ENODEV, errno.ENXIO):
        return (f"no such device: check the device path (plugged in? see ls /dev/serial/by-id/) and, "
                f"if it exists, that your user is in the `dialout` group; {test}")
    return f"check the device path, that your user is in the `dialout` group, and the cable; {test}"


__all__ = ["serial_hint"]
