"""One role of the wrapyfi 0.5.0 ZeroMQ peer in bench/broker.py, run as its own process (wrapyfi's middleware is a
per-process singleton).

    python bench/wrapyfi_peer.py ROLE --pub-port P --sub-port S [--topic T] [--count N] [--seconds S]

Roles: ``proxy`` (wrapyfi's XPUB/XSUB forwarder, the "broker" of its ZeroMQ pub/sub), ``frames`` (30 fps JPEG as a
numpy array in a NativeObject), ``sink`` (listens to the frames), ``pinger`` (expression dicts at 200 Hz with a send
stamp), ``receiver`` (listens to them and records receive - stamp), ``tpub`` / ``tsub`` (64-byte throughput).
Protocol with the parent: the role prints ``ready`` once set up, waits for a line on stdin, runs, prints one JSON
line with its result and exits. Publishers and listeners run with ``should_wait=False`` and wrapyfi's connection
monitor off (it only serves ``should_wait``; the parent waits for every role to be ready instead), and never start
a proxy of their own: the ``proxy`` role is the one proxy of the run.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np
from wrapyfi.listeners.zeromq import ZeroMQNativeObjectListener
from wrapyfi.middlewares.zeromq import ZeroMQMiddlewarePubSubPublish
from wrapyfi.publishers.zeromq import ZeroMQNativeObjectPublisher

POLL_MS = 100  # how long one wait on the listener's socket may block before the loop checks its deadline


def done(result: dict) -> None:
    """Print the role's one result line and leave at once (wrapyfi's atexit teardown can hang on a live context)."""
    print(json.dumps(result), flush=True)
    os._exit(0)


def go() -> None:
    """Tell the parent this role is set up, then wait for its start line."""
    print("ready", flush=True)
    sys.stdin.readline()


def endpoints(args: argparse.Namespace) -> dict:
    return {
        "socket_ip": "127.0.0.1",
        "socket_pub_port": args.pub_port,
        "socket_sub_port": args.sub_port,
        "start_proxy_broker": False,
        "start_pubsub_monitor_broker": False,
    }


def publisher(args: argparse.Namespace, topic: str) -> ZeroMQNativeObjectPublisher:
    pub = ZeroMQNativeObjectPublisher(f"pub{os.getpid()}", topic, should_wait=False, **endpoints(args))
    if not pub.establish(repeats=10):
        done({"error": f"publisher on {topic} not established"})
    return pub


def listener(args: argparse.Namespace, topic: str) -> ZeroMQNativeObjectListener:
    ep = endpoints(args)
    del ep["socket_sub_port"], ep["start_proxy_broker"]
    lis = ZeroMQNativeObjectListener(f"lis{os.getpid()}", topic, should_wait=False, **ep)
    if not lis.establish(repeats=10):
        done({"error": f"listener on {topic} not established"})
    return lis


def listen_loop(lis: ZeroMQNativeObjectListener, until: float, on_obj, stop=None) -> None:  # noqa: ANN001
    """Loop on wrapyfi's polling listen(); when it has nothing, block on the socket it polls (no busy loop).

    ``lis._socket`` is the SUB socket wrapyfi's listen() polls with timeout 0; waiting on it is the best case for
    the reference (a fixed sleep between polls would add up to that sleep to every message).
    """
    sock = lis._socket
    while time.monotonic() < until and not (stop and stop()):
        obj = lis.listen()
        if obj is None:
            sock.poll(POLL_MS)
            continue
        on_obj(obj)


def role_proxy(args: argparse.Namespace) -> None:
    # What a wrapyfi publisher does on first use with WRAPYFI_ZEROMQ_START_PROXY_BROKER left at its default: bind
    # XPUB on the pub port (listeners connect there) and XSUB on the sub port (publishers connect there) and run
    # zmq.proxy between them. Spawned as a thread here so this process *is* the proxy (its CPU time is measurable).
    ZeroMQMiddlewarePubSubPublish.activate(
        socket_pub_address=f"tcp://127.0.0.1:{args.pub_port}",
        socket_sub_address=f"tcp://127.0.0.1:{args.sub_port}",
        start_proxy_broker=True,
        proxy_broker_spawn="thread",
        pubsub_monitor_topic="ZEROMQ/CONNECTIONS",
        start_pubsub_monitor_broker=False,
        pubsub_monitor_listener_spawn="thread",
    )
    go()
    sys.stdin.readline()  # the parent closes stdin (or kills us) at the end of the run
    done({})


def role_frames(args: argparse.Namespace) -> None:
    pub = publisher(args, args.topic)
    data = np.frombuffer(Path(args.jpeg).read_bytes(), dtype=np.uint8)
    go()
    end = time.monotonic() + args.seconds
    nxt = time.monotonic()
    seq = 0
    while time.monotonic() < end:
        pub.publish({"width": 320, "height": 240, "encoding": "jpeg", "source": "cam0", "seq": seq,
                     "stamp": time.time_ns() // 1000, "data": data})
        seq += 1
        nxt += 1 / 30
        time.sleep(max(0.0, nxt - time.monotonic()))
    done({"sent": seq})


def role_sink(args: argparse.Namespace) -> None:
    lis = listener(args, args.topic)
    n = 0

    def count(_obj: object) -> None:
        nonlocal n
        n += 1

    go()
    listen_loop(lis, time.monotonic() + args.seconds + 1, count)
    done({"received": n})


def role_pinger(args: argparse.Namespace) -> None:
    pub = publisher(args, args.topic)
    calls: list[float] = []
    go()
    end = time.monotonic() + args.seconds
    seq = 0
    while time.monotonic() < end:
        obj = {"category": 1, "source": "esr9", "seq": seq, "stamp": time.time_ns() // 1000, "confidence": 0.875}
        t0 = time.perf_counter_ns()
        pub.publish(obj)
        calls.append((time.perf_counter_ns() - t0) / 1000)
        seq += 1
        time.sleep(0.005)
    done({"sent": seq, "publish_us": calls})


def role_receiver(args: argparse.Namespace) -> None:
    lis = listener(args, args.topic)
    lat: list[float] = []

    def record(obj: dict) -> None:
        lat.append(time.time_ns() // 1000 - obj["stamp"])

    go()
    listen_loop(lis, time.monotonic() + args.seconds + 1, record)
    done({"latency_us": lat})


def role_tpub(args: argparse.Namespace) -> None:
    pub = publisher(args, args.topic)
    payload = "x" * 62  # JSON-encoded: a 64-byte string on the wire
    go()
    t0 = time.monotonic()
    for _ in range(args.count):
        pub.publish(payload)
    done({"pub": time.monotonic() - t0})


def role_tsub(args: argparse.Namespace) -> None:
    lis = listener(args, args.topic)
    n = 0
    first = last = 0.0

    def count(_obj: object) -> None:
        nonlocal n, first, last
        last = time.monotonic()
        if not n:
            first = last
        n += 1

    go()
    started = time.monotonic()
    # Stop at the expected count, or 3 s after the last message (QoS-0-like: ZeroMQ drops at its high-water marks).
    listen_loop(lis, started + 120, count,
                stop=lambda: n >= args.count or time.monotonic() - (last or started) > 3.0)
    done({"n": n, "first": first, "last": last})


ROLES = {
    "proxy": role_proxy, "frames": role_frames, "sink": role_sink, "pinger": role_pinger,
    "receiver": role_receiver, "tpub": role_tpub, "tsub": role_tsub,
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("role", choices=sorted(ROLES))
    ap.add_argument("--pub-port", type=int, required=True, help="proxy XPUB port (listeners connect here)")
    ap.add_argument("--sub-port", type=int, required=True, help="proxy XSUB port (publishers connect here)")
    ap.add_argument("--topic", default="/bench/expr")
    ap.add_argument("--count", type=int, default=0)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--jpeg", default="")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)  # wrapyfi warns on every construction that ZeroMQ pub/sub is TCP only
    ROLES[args.role](args)


if __name__ == "__main__":
    main()
