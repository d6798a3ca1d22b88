"""Benchmark ferhal.yarp against the real YARP 3.5.0 tools in the same run (docs/YARP.md; .ci/build-yarp).

Run (as root: it makes a private network namespace like the tests): python bench/yarp.py [--calls N]
1. RPC ``set all hap`` round trip against ``yarp rpcserver`` (fed ``[ok]``), warm connection: ferhal.yarp's
   ``Connection.rpc`` per call, vs the real ``yarp rpc`` tool sending the same bottle from stdin (its per-call
   time is (T(N+1 lines) - T(1 line)) / N, so the tool's start-up is left out).
2. ``show()`` -> last bottle read: the icub-yarp driver in raw mode, sad <-> surprise (3 one-string bottles,
   1 ms apart), until ``yarp read`` on the raw port printed the last one; the goal is p50 <= 1 ms plus the gaps.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from tempfile import TemporaryDirectory

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import ferhal  # noqa: E402
from ferhal.yarp import NameServer, Vocab, connect, query  # noqa: E402

YARP = Path(os.environ.get("FERHAL_YARP_DIR") or Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
            / "ferhal-ci" / "yarp-3.5.0")


def wait_port(server: NameServer, name: str) -> None:
    for _ in range(400):
        try:
            if query(server, name, timeout=1) is not None:
                time.sleep(0.2)
                return
        except ferhal.errors.DriverError:
            pass
        time.sleep(0.05)
    raise SystemExit(f"{name} never registered")


def pct(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=2000, help="RPCs per side (default 2000)")
    ap.add_argument("--shows", type=int, default=300, help="show() calls (default 300)")
    args = ap.parse_args()
    if not (YARP / "bin" / "yarp").is_file():
        raise SystemExit(f"no YARP at {YARP}: run .ci/build-yarp")
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.unshare(0x40000000) != 0:
        raise SystemExit("cannot make a network namespace (run as root)")
    subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
    with TemporaryDirectory() as tmp:
        (Path(tmp) / "yarp.conf").write_text("127.0.0.1 10000 yarp\n")
        env = dict(os.environ, LD_LIBRARY_PATH=str(YARP / "lib"), YARP_CONFIG_HOME=tmp, YARP_IP="127.0.0.1")
        server = NameServer("127.0.0.1", 10000)
        procs = [subprocess.Popen([str(YARP / "bin" / "yarpserver"), "--ip", "127.0.0.1", "--socket", "10000",
                                   "--portdb", ":memory:", "--subdb", ":memory:"], env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
        try:
            wait_port(server, "/root")
            n = args.calls
            rpcs = subprocess.Popen([str(YARP / "bin" / "yarp"), "rpcserver", "/bench/rpc"], env=env,
                                    stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            procs.append(rpcs)
            assert rpcs.stdin is not None
            rpcs.stdin.write(b"[ok]\n" * (3 * n + 200))
            rpcs.stdin.flush()
            wait_port(server, "/bench/rpc")
            conn = connect("/bench/rpc", server)
            for _ in range(100):
                conn.rpc(["set", "all", "hap"])
            per: list[float] = []
            for _ in range(n):
                t = time.perf_counter()
                reply = conn.rpc(["set", "all", "hap"])
                per.append(time.perf_counter() - t)
                assert reply == [Vocab("ok")]
            conn.close()

            def tool(lines: int) -> float:
                t = time.perf_counter()
                out = subprocess.run([str(YARP / "bin" / "yarp"), "rpc", "/bench/rpc"], env=env,
                                     input="set all hap\n" * lines, capture_output=True, text=True, timeout=600)
                elapsed = time.perf_counter() - t
                assert out.stdout.count("[ok]") == lines, out.stdout[-300:]
                return elapsed

            t1 = min(tool(1) for _ in range(3))
            tn = tool(n + 1)
            tool_per = (tn - t1) / n
            ours = statistics.median(per)
            print(f"RPC set all hap, {n} calls, warm: ferhal.yarp p50 {ours * 1e3:.3f} ms, p90 "
                  f"{pct(per, 0.9) * 1e3:.3f} ms, p99 {pct(per, 0.99) * 1e3:.3f} ms; `yarp rpc` tool "
                  f"{tool_per * 1e3:.3f} ms per call (start-up {t1 * 1e3:.0f} ms left out); "
                  f"tool/ferhal {tool_per / ours:.2f}x")

            reader = subprocess.Popen(["stdbuf", "-oL", str(YARP / "bin" / "yarp"), "read", "/icub/face/raw/in"],
                                      env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
            procs.append(reader)
            wait_port(server, "/icub/face/raw/in")
            arrivals: list[tuple[float, str]] = []
            got = threading.Condition()

            def pump() -> None:
                assert reader.stdout is not None
                for raw in reader.stdout:
                    line = raw.decode(errors="replace").strip()
                    with got:
                        arrivals.append((time.perf_counter(), line))
                        got.notify_all()

            threading.Thread(target=pump, daemon=True).start()
            d = ferhal.open_driver("icub-yarp", mode="raw", yarp_server="127.0.0.1:10000")
            lat: list[float] = []
            # sad <-> surprise: L, R and M change every time, 3 bottles and 2 gaps of 1 ms per show
            faces = [("surprise", "M16"), ("sad", "M38")]
            d.show("sad")
            time.sleep(0.5)
            for i in range(args.shows):
                name, last = faces[i % 2]
                with got:
                    arrivals.clear()
                t = time.perf_counter()
                d.show(name)
                with got:
                    got.wait_for(lambda last=last: any(x[1] == last for x in arrivals), timeout=5)
                    hit = [a for a, text in arrivals if text == last]
                if hit:
                    lat.append(hit[0] - t)
            d.close()
            p50 = statistics.median(lat) * 1e3
            print(f"show() -> last bottle printed by `yarp read`: {len(lat)} shows, p50 {p50:.2f}"
                  f" ms, p90 {pct(lat, 0.9) * 1e3:.2f} ms (3 bottles per show, 2 gaps of 1 ms: goal p50 <= 3 ms)")
        finally:
            for p in reversed(procs):
                p.terminate()
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
    return 0


if __name__ == "__main__":
    sys.exit(main())
