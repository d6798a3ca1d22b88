"""Every protocol vector, framed and sent over the emulated UART, gets the Python codec's verdict
from the firmware (the C codec on a Cortex-M3). Not run against the mock: its parser is a small
lenient subset on purpose (it reads only the keys a LED board needs)."""

from __future__ import annotations

from ferhal.protocol import ExpressionMessage, ProtocolError, decode, frame_bytes
from ferhal.protocol.testvectors import load

VECTORS = [(f"{name}:{v['name']}", bytes.fromhex(v["hex"])) for name in ("valid.json", "accepted.json", "invalid.json")
           for v in load(name)]


def python_verdict(data: bytes) -> tuple[bool, int | None]:
    """(accepted, category if it is an expression) by the Python codec."""
    try:
        msg = decode(data)
    except ProtocolError:
        return False, None
    return True, int(msg.category) if isinstance(msg, ExpressionMessage) else None


def test_every_vector_gets_the_python_codecs_verdict(qemu_board, uart_of) -> None:
    uart = uart_of(qemu_board)
    _, before = uart.probe()
    verdicts = []
    for name, data in VECTORS:
        ok, category = python_verdict(data)
        uart.write(frame_bytes(data))
        if category is not None:
            uart.category = category  # the board shows it now
        _, after = uart.probe(avoid=category)
        # a good frame adds one to "shown" if it is an expression; the probe adds one more
        expected = (0 if ok else 1, 2 if category is not None else 1)
        verdicts.append((name, (after.bad - before.bad, after.shown - before.shown), expected))
        before = after
    wrong = [(n, got, want) for n, got, want in verdicts if got != want]
    assert wrong == [], f"(vector, (bad, shown) deltas, expected): {wrong}"
    assert len(verdicts) == len(VECTORS) and len(VECTORS) >= 90
