"""``ferhal-cam``: publish FrameMessages from a webcam, video file, RTSP URL, image or folder of images.

The pure parts (opening a source, encoding a frame, pacing) are importable; :func:`main` is the bus shell.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ferhal import ConfigError, FerhalError
from ferhal.bus import BusError
from ferhal.bus.cli import add_common_arguments, add_wait_argument, broker_error, connect_bus, setup_logging
from ferhal.bus.topics import check_topic
from ferhal.protocol import Encoding, FrameMessage, State, next_seq, now_us
from ferhal.protocol.messages import check_source

log = logging.getLogger("ferhal.cam")

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".ppm", ".pgm", ".tif", ".tiff", ".webp"}
ENCODINGS = {"jpeg": Encoding.JPEG, "png": Encoding.PNG, "bgr8": Encoding.BGR8}


def parse_size(text: str) -> tuple[int, int] | None:
    """``"320x240"`` -> (320, 240); ``"native"`` / ``""`` -> None (keep the source's size)."""
    if not text or text == "native":
        return None
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size {text!r}: must be WIDTHxHEIGHT, e.g. 320x240") from None
    if not (1 <= w <= 16384 and 1 <= h <= 16384):
        raise ConfigError(f"--size {text!r}: each side must be 1..16384")
    return w, h


def _images(paths: list[Path], loop: bool) -> Iterator[np.ndarray]:
    import cv2

    while True:
        shown = 0
        for p in paths:
            img = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if img is None:
                log.warning("skipping %s: not a readable image", p)
                continue
            shown += 1
            yield img
        if not loop or not shown:
            return


def _capture(spec: str | int, loop: bool) -> Iterator[np.ndarray]:
    import cv2

    cap = cv2.VideoCapture(spec)
    if not cap.isOpened():
        raise ConfigError(f"source {spec!r}: OpenCV cannot open it (no such camera, file or stream)")
    return _read(cap, loop and isinstance(spec, str) and Path(spec).is_file())


def _read(cap, loop: bool) -> Iterator[np.ndarray]:  # noqa: ANN001 - cv2.VideoCapture
    import cv2

    try:
        while True:
            ok, img = cap.read()
            if not ok:
                if loop:
                    cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                    ok, img = cap.read()
                if not ok:
                    return
            yield img
    finally:
        cap.release()


def open_source(spec: str, loop: bool = False) -> Iterator[np.ndarray]:
    """BGR images from ``spec``: a webcam index (``0``), an image, a folder of images, a video or a URL."""
    if spec.isdigit():
        return _capture(int(spec), loop)
    path = Path(spec)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise ConfigError(
                f"source {spec!r}: folder holds no images ({', '.join(sorted(IMAGE_SUFFIXES))})"
            )
        return _images(files, loop)
    if path.suffix.lower() in IMAGE_SUFFIXES:
        if not path.is_file():
            raise ConfigError(f"source {spec!r}: no such image file")
        return _images([path], loop)
    if "://" not in spec and not path.is_file():
        raise ConfigError(f"source {spec!r}: not a camera index, file, folder or URL")
    return _capture(spec, loop)


def make_frame(
    img: np.ndarray,
    *,
    encoding: Encoding,
    source: str,
    seq: int,
    stamp: int,
    size: tuple[int, int] | None = None,
    quality: int = 80,
) -> FrameMessage:
    """Resize (if asked) and encode one BGR image as a FrameMessage."""
    import cv2

    if size is not None and (img.shape[1], img.shape[0]) != size:
        img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    h, w = img.shape[:2]
    if encoding == Encoding.BGR8:
        data = np.ascontiguousarray(img).tobytes()
    else:
        ext, params = (
            (".jpg", [cv2.IMWRITE_JPEG_QUALITY, quality]) if encoding == Encoding.JPEG else (".png", [])
        )
        ok, buf = cv2.imencode(ext, img, params)
        if not ok:
            raise FerhalError(f"cannot encode a {w}x{h} image as {encoding.name.lower()}")
        data = buf.tobytes()
    return FrameMessage(source=source, seq=seq, stamp=stamp, width=w, height=h, encoding=encoding, data=data)


class Pacer:
    """Sleeps to hold a target rate; when late by more than a period it resets instead of bursting."""

    def __init__(self, fps: float, stop: threading.Event | None = None) -> None:
        if not 0 < fps < float("inf"):  # nan stopped the loop, inf made it spin without sleeping
            raise ConfigError(f"--fps {fps}: must be a finite number > 0")
        self.period = 1.0 / fps
        self.stop = stop or threading.Event()
        self._next = time.monotonic()

    def wait(self) -> bool:
        """Block until the next tick; False if stopped meanwhile."""
        self._next += self.period
        delay = self._next - time.monotonic()
        if delay < -self.period:
            self._next = time.monotonic()
            return not self.stop.is_set()
        if delay > 0:
            return not self.stop.wait(delay)
        return not self.stop.is_set()


def build_parser() -> argparse.ArgumentParser:
    """The ferhal-cam argument parser."""
    p = argparse.ArgumentParser(prog="ferhal-cam", description=__doc__.splitlines()[0])
    p.add_argument(
        "source",
        nargs="?",
        default="0",
        help="webcam index, video file, rtsp:// URL, image file or folder of images (default 0)",
    )
    p.add_argument(
        "--camera", default="cam0", help="camera name: topic ferhal/frames/<camera> and source field"
    )
    p.add_argument("--topic", default=None, help="frames topic (default ferhal/frames/<camera>)")
    p.add_argument("--fps", type=float, default=30.0, help="target frames per second (default 30)")
    p.add_argument("--size", default="320x240", help="WIDTHxHEIGHT or 'native' (default 320x240)")
    p.add_argument(
        "--encoding", choices=sorted(ENCODINGS), default="jpeg", help="frame encoding (default jpeg)"
    )
    p.add_argument("--quality", type=int, default=80, help="JPEG quality 1..100 (default 80)")
    p.add_argument("--loop", action="store_true", help="start files and folders again at the end")
    p.add_argument("--count", type=int, default=0, help="stop after this many frames (0 = no limit)")
    p.add_argument("--node", default=None, help="node name for ferhal/status/<node> (default cam-<camera>)")
    add_common_arguments(p)  # --broker, -v/-q, as every bus tool has them
    add_wait_argument(p)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ferhal-cam``."""
    args = build_parser().parse_args(argv)
    setup_logging(args)
    topic = args.topic or f"ferhal/frames/{args.camera}"
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        if not 1 <= args.quality <= 100:
            raise ConfigError(f"--quality {args.quality}: must be 1..100")
        size = parse_size(args.size)
        check_topic(topic)  # checked now, not at the first frame
        check_source(args.camera)
        frames = open_source(args.source, loop=args.loop)
        pacer = Pacer(args.fps, stop)
        bus = connect_bus(args.broker, args.node or f"cam-{args.camera}", wait=args.wait, stop=stop, log=log)
    except BusError as exc:
        print(f"ferhal-cam: cannot start: {broker_error(exc)}", file=sys.stderr)
        return 1
    except (FerhalError, OSError, ImportError) as exc:
        print(f"ferhal-cam: cannot start: {exc}", file=sys.stderr)
        return 1
    if bus is None:
        return 0  # stopped while waiting for the broker
    seq = sent = 0
    try:
        bus.set_status(State.ONLINE, f"{args.source} -> {topic} at {args.fps:g} fps")
        for img in frames:
            stamp = now_us()
            msg = make_frame(
                img,
                encoding=ENCODINGS[args.encoding],
                source=args.camera,
                seq=seq,
                stamp=stamp,
                size=size,
                quality=args.quality,
            )
            bus.publish(topic, msg)
            seq, sent = next_seq(seq), sent + 1
            if args.count and sent >= args.count:
                break
            if not pacer.wait():
                break
    except FerhalError as exc:
        log.error("stopping: %s", exc)
        return 1
    finally:
        bus.close()  # publishes our offline status (a clean disconnect does not fire the will)
    log.info("sent %d frames to %s", sent, topic)
    return 0


if __name__ == "__main__":
    sys.exit(main())
