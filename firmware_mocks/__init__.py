"""Mock devices that behave like the hardware (written from HARDWARE.md, importing no driver code)."""
