"""``ferhal-mock DEVICE ...``: start a mock device and print where it is."""

from __future__ import annotations

import sys

from ferhal.dispatch import dispatch

#: device name -> (module with ``main(argv) -> int``, one-line summary)
DEVICES: dict[str, tuple[str, str]] = {
    "icub-face": ("ferhal.firmware_mocks.icub_face", "an iCub classic face board on a pseudo-terminal"),
    "pepper": ("ferhal.firmware_mocks.naoqi_leds", "a NAOqi ALLeds service on loopback (libqi)"),
    "led-board": ("ferhal.firmware_mocks.led_board", "a protocol-v1 LED board on a pty or virtual CAN"),
    "icub-yarp": ("ferhal.firmware_mocks.icub_yarp", "an iCub face on YARP: emotionInterface and the face raw port"),
    "yarp-server": ("ferhal.firmware_mocks.yarp_names", "a tiny YARP name server (text protocol) on loopback"),
}


def main(argv: list[str] | None = None) -> int:
    """Dispatch to the mock named by the first argument."""
    return dispatch("ferhal-mock", DEVICES, sys.argv[1:] if argv is None else list(argv), what="DEVICE")


if __name__ == "__main__":
    sys.exit(main())
