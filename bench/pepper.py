"""Benchmark: Pepper driver ``show()`` -> the ALLeds mock receiving the calls, against a bare qi client.

Both run in one process against one mock on loopback (libqi), alternating sample by sample so load
on the shared machine hits both alike. Latency is from just before ``show()`` (or the bare client's
first call) to the mock's receipt stamp of the last call of that change (time.monotonic, one clock).
The peer makes the same calls: ``fadeRGB(group, colour, fade)`` async for each default group.

    python bench/pepper.py [--n 2000] [--groups FaceLeds ChestLeds]
"""

from __future__ import annotations

import argparse
import statistics
import time

import ferhal
from ferhal.firmware_mocks.naoqi_leds import NaoqiLedsMock

COLOURS = {ferhal.Expression.HAPPY: 0x00FF00, ferhal.Expression.SAD: 0x0000FF}


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="samples per side (default 2000)")
    ap.add_argument("--groups", nargs="+", default=["FaceLeds", "ChestLeds"])
    ap.add_argument("--fade", type=float, default=0.0)
    args = ap.parse_args()

    import qi

    mock = NaoqiLedsMock()
    mock.start()
    driver = ferhal.open_driver("pepper", url=mock.url, groups=args.groups, fade=args.fade)
    peer_session = qi.Session()
    peer_session.connect(mock.url)
    leds = peer_session.service("ALLeds")
    k = len(args.groups)
    lat = {"driver": [], "peer": []}
    ret = {"driver": [], "peer": []}
    order = list(COLOURS)
    try:
        for i in range(args.n + 50):  # the first 50 of each are warm-up
            expression = order[i % 2]
            colour = COLOURS[expression]
            for side in ("driver", "peer"):
                base = mock.call_count
                t0 = time.monotonic()
                if side == "driver":
                    driver.show(expression)
                else:
                    for g in args.groups:
                        leds.fadeRGB(g, colour, args.fade, _async=True)
                t1 = time.monotonic()
                if not mock.wait_for_calls(base + k, timeout=10):
                    raise SystemExit(f"{side}: the mock did not receive {k} calls within 10 s")
                got = mock.calls_since(base)
                assert all(c.args[1] == colour for c in got), got
                if i >= 50:
                    lat[side].append(max(c.mono for c in got) - t0)
                    ret[side].append(t1 - t0)
    finally:
        peer_session.close()
        driver.close()
        mock.stop()

    def us(x: float) -> str:
        return f"{x * 1e6:,.0f} µs"

    print(f"pepper bench: {args.n} changes per side, groups {' '.join(args.groups)} ({k} calls a change)")
    print(f"{'':22} {'p50':>10} {'p99':>10} {'mean':>10}")
    for side in ("driver", "peer"):
        v = lat[side]
        print(f"{side + ' show->received':22} {us(pct(v, .5)):>10} {us(pct(v, .99)):>10} {us(statistics.fmean(v)):>10}")
    for side in ("driver", "peer"):
        v = ret[side]
        print(f"{side + ' call returns':22} {us(pct(v, .5)):>10} {us(pct(v, .99)):>10} {us(statistics.fmean(v)):>10}")
    for q, name in ((0.5, "p50"), (0.99, "p99")):
        r = pct(lat["driver"], q) / pct(lat["peer"], q)
        print(f"ratio driver/peer show->received {name}: {r:.2f}x")
    r = pct(ret["driver"], 0.5) / pct(ret["peer"], 0.5)
    print(f"ratio driver/peer call-return p50: {r:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
