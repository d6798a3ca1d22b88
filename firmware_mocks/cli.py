"""``ferhal-mock DEVICE ...``: start a mock device and print where it is."""

from __future__ import annotations

import importlib
import sys

#: device name -> (module, one-line summary); each module has ``main(argv) -> int``.
DEVICES: dict[str, tuple[str, str]] = {
    "icub-face": ("ferhal.firmware_mocks.icub_face", "an iCub classic face board on a pseudo-terminal"),
    "pepper": ("ferhal.firmware_mocks.naoqi_leds", "a NAOqi ALLeds service on loopback (libqi)"),
    "led-board": ("ferhal.firmware_mocks.led_board", "a protocol-v1 LED board on a pty or virtual CAN"),
}


def _usage() -> str:
    lines = ["usage: ferhal-mock DEVICE [options]", "", "devices:"]
    lines += [f"  {name:<10} {summary}" for name, (_, summary) in DEVICES.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Dispatch to the mock named by the first argument."""
    args = sys.argv[1:] if argv is None else argv
    if not args or args[0] in ("-h", "--help"):
        print(_usage())
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in DEVICES:
        print(f"ferhal-mock: unknown device {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    try:
        module = importlib.import_module(DEVICES[name][0])
    except ImportError as exc:
        print(f"ferhal-mock: {name} is not available: {exc}", file=sys.stderr)
        return 1
    return int(module.main(rest))


if __name__ == "__main__":
    sys.exit(main())
