"""Mock devices that behave like the hardware (written from docs/HARDWARE.md, importing no driver code)."""
