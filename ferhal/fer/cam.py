"""``ferhal-cam``: publish FrameMessages from a webcam, video file, RTSP URL, image or folder of images.

The pure parts (opening a source, fitting and encoding a frame, pacing) are importable; :func:`main` is the
bus shell. Its defaults are a topology ``camera``'s (ferhal/topology/schema.toml): 30 fps, native size,
jpeg quality 85, files and folders looped; a resize keeps the aspect ratio (letterbox) unless ``--fit`` says not.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from collections.abc import Generator
from pathlib import Path

import numpy as np

from ferhal import ConfigError, FerhalError
from ferhal.bus import BusError
from ferhal.bus.cli import add_common_arguments, add_wait_argument, broker_error, connect_bus, setup_logging
from ferhal.bus.topics import check_topic
from ferhal.clihelp import finish
from ferhal.protocol import Encoding, FrameMessage, ProtocolError, State, next_seq, now_us
from ferhal.protocol.messages import check_source

from .images import DEFAULT_MAX_PIXELS, max_pixels_arg, set_opencv_budget

log = logging.getLogger("ferhal.cam")

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".ppm", ".pgm", ".tif", ".tiff", ".webp"}
ENCODINGS = {"jpeg": Encoding.JPEG, "png": Encoding.PNG, "bgr8": Encoding.BGR8}
#: how an image meets another frame size: scaled whole with black bars, scaled to fill and cut, or distorted
FITS = ("letterbox", "crop", "stretch")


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


def _images(paths: list[Path], loop: bool, repeat: int = 1) -> Generator[np.ndarray, None, None]:
    import cv2

    while True:
        shown = 0
        for p in paths:
            try:
                img = cv2.imread(str(p), cv2.IMREAD_COLOR)
            except cv2.error:  # over OpenCV's pixel limit (--max-pixels), or a decoder's own refusal
                log.warning("skipping %s: OpenCV refused it (more pixels than --max-pixels?)", p)
                continue
            if img is None:
                log.warning("skipping %s: not a readable image", p)
                continue
            shown += 1
            for _ in range(max(1, repeat)):
                yield img
        if not loop or not shown:
            return


def _capture(spec: str | int, loop: bool) -> Generator[np.ndarray, None, None]:
    import cv2

    cap = cv2.VideoCapture(spec)
    if not cap.isOpened():
        raise ConfigError(f"source {spec!r}: OpenCV cannot open it (no such camera, file or stream)")
    return _read(cap, loop and isinstance(spec, str) and Path(spec).is_file())


def _read(cap, loop: bool) -> Generator[np.ndarray, None, None]:  # noqa: ANN001 - cv2.VideoCapture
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


def is_image_source(spec: str) -> bool:
    """True for an image file or a folder (the sources ``--hold`` applies to)."""
    path = Path(spec)
    return not spec.isdigit() and (path.is_dir() or path.suffix.lower() in IMAGE_SUFFIXES)


def open_source(spec: str, loop: bool = False, repeat: int = 1) -> Generator[np.ndarray, None, None]:
    """BGR images from ``spec``: a webcam index (``0``), an image, a folder of images, a video or a URL.

    ``repeat``: how many frames each image of an image file or folder is sent for (``--hold`` × fps).
    """
    if spec.isdigit():
        return _capture(int(spec), loop)
    path = Path(spec)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise ConfigError(
                f"source {spec!r}: folder holds no images ({', '.join(sorted(IMAGE_SUFFIXES))})"
            )
        return _images(files, loop, repeat)
    if path.suffix.lower() in IMAGE_SUFFIXES:
        if not path.is_file():
            raise ConfigError(f"source {spec!r}: no such image file")
        return _images([path], loop, repeat)
    if "://" not in spec and not path.is_file():
        raise ConfigError(f"source {spec!r}: not a camera index, file, folder or URL")
    return _capture(spec, loop)


def fit_image(img: np.ndarray, size: tuple[int, int], fit: str = "letterbox") -> np.ndarray:
    """``img`` at ``size`` (width, height): ``letterbox`` scales it whole and centres it on black bars,
    ``crop`` scales it to fill and cuts the centre out, ``stretch`` distorts it to the new shape."""
    import cv2

    if fit not in FITS:
        raise ConfigError(f"--fit {fit!r}: must be one of {', '.join(FITS)}")
    w, h = size
    ih, iw = img.shape[:2]
    if (iw, ih) == (w, h):
        return img
    if fit == "stretch" or iw * h == ih * w:
        return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    scale = min(w / iw, h / ih) if fit == "letterbox" else max(w / iw, h / ih)
    sw, sh = max(1, round(iw * scale)), max(1, round(ih * scale))
    scaled = cv2.resize(img, (sw, sh), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    if fit == "crop":
        x, y = (sw - w) // 2, (sh - h) // 2
        return np.ascontiguousarray(scaled[y : y + h, x : x + w])
    out = np.zeros((h, w) + img.shape[2:], dtype=img.dtype)
    x, y = (w - sw) // 2, (h - sh) // 2
    out[y : y + sh, x : x + sw] = scaled
    return out


def make_frame(
    img: np.ndarray,
    *,
    encoding: Encoding,
    source: str,
    seq: int,
    stamp: int,
    size: tuple[int, int] | None = None,
    quality: int = 85,
    fit: str = "letterbox",
) -> FrameMessage:
    """Fit to ``size`` (if asked; see :func:`fit_image`) and encode one BGR image as a FrameMessage."""
    import cv2

    if size is not None:
        img = fit_image(img, size, fit)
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
    p.add_argument("--size", default="native", help="WIDTHxHEIGHT or 'native' (default native)")
    p.add_argument("--fit", choices=FITS, default="letterbox",
                   help="how an image meets --size: letterbox keeps the aspect ratio with black bars, crop "
                        "fills and cuts the edges, stretch distorts (default letterbox)")
    p.add_argument(
        "--encoding", choices=sorted(ENCODINGS), default="jpeg", help="frame encoding (default jpeg)"
    )
    p.add_argument("--quality", type=int, default=85, help="JPEG quality 1..100 (default 85)")
    p.add_argument("--loop", action=argparse.BooleanOptionalAction, default=True,
                   help="start files and folders again at the end (default on; --no-loop: stop)")
    p.add_argument("--hold", type=float, default=0.0, metavar="SECONDS",
                   help="image files and folders: send each image for this long (for photos of faces, a few "
                        "seconds, so the smoothing filter settles on each); 0 = one frame each (default 0)")
    p.add_argument("--count", type=int, default=0, help="stop after this many frames (default 0 = no limit)")
    p.add_argument("--node", default=None, help="node name for ferhal/status/<node> (default cam-<camera>)")
    p.add_argument(
        "--max-pixels",
        type=max_pixels_arg,
        default=DEFAULT_MAX_PIXELS,
        help="OpenCV refuses to decode images of more pixels (width x height) (default %(default)s)",
    )
    add_common_arguments(p)  # --broker, -v/-q, as every bus tool has them
    add_wait_argument(p)
    return finish(p)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ferhal-cam``."""
    args = build_parser().parse_args(argv)
    set_opencv_budget(args.max_pixels)  # before cv2 is imported: OpenCV reads it once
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
        if not 0 <= args.hold < float("inf"):
            raise ConfigError(f"--hold {args.hold}: must be a finite number of seconds >= 0")
        pacer = Pacer(args.fps, stop)
        images = is_image_source(args.source)
        repeat = max(1, round(args.hold * args.fps)) if images else 1
        frames = open_source(args.source, loop=args.loop, repeat=repeat)
        bus = connect_bus(args.broker, args.node or f"cam-{args.camera}", wait=args.wait, stop=stop, log=log)
    except BusError as exc:
        print(f"ferhal-cam: cannot start: {broker_error(exc)}", file=sys.stderr)
        return 1
    except (ConfigError, ProtocolError) as exc:  # a bad option, topic or source: exit 2, never worth restarting
        print(f"ferhal-cam: cannot start: {exc}", file=sys.stderr)
        return 2
    except (FerhalError, OSError, ImportError) as exc:  # a runtime failure
        print(f"ferhal-cam: cannot start: {exc}", file=sys.stderr)
        return 1
    if bus is None:
        return 0  # stopped while waiting for the broker
    seq = sent = 0
    shape = f"{size[0]}x{size[1]} ({args.fit})" if size else "native size"
    held = f", each image held {args.hold:g} s" if images else ""
    quality = f" q{args.quality}" if args.encoding == "jpeg" else ""
    log.info("%s -> %s at %g fps, %s, %s%s%s, on %s", args.source, topic, args.fps, shape, args.encoding,
             quality, held, bus.url)  # the URL's str() never shows a password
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
                fit=args.fit,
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
