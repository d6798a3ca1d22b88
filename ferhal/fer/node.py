"""``ferhal-fer``: run a FER model on the newest frame of a frames topic and publish expressions.

The core, :class:`FerNode.process`, turns one FrameMessage into one ExpressionMessage (or None)
and never raises on bad input; :func:`main` is the thin bus shell around it.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from collections import Counter, deque
from typing import Any

from ferhal import ConfigError, FerhalError
from ferhal.bus import BusError
from ferhal.bus.cli import (
    add_common_arguments,
    add_wait_argument,
    broker_error,
    connect_bus,
    setup_logging,
)
from ferhal.bus.topics import check_pattern, check_topic
from ferhal.clihelp import finish
from ferhal.protocol import Expression, ExpressionMessage, State, next_seq, now_us
from ferhal.protocol.messages import check_source

from .detect import DETECTORS
from .images import DEFAULT_MAX_PIXELS, max_pixels_arg, set_opencv_budget
from .metadata import ModelInfo, never_outputs
from .recognizer import Recognizer
from .smoothing import ModeFilter
from .tracking import TRACKS, FaceTracker

log = logging.getLogger("ferhal.fer")


class FerNode:
    """Per frame: recognise, follow one face across frames, smooth its category, build the message."""

    def __init__(
        self,
        recognizer: Recognizer,
        source: str = "esr9",
        smoother: ModeFilter | None = None,
        track: str = "largest",
        no_face_warning: int = 30,
    ) -> None:
        if track not in TRACKS:
            raise FerhalError(f"track={track!r}: must be one of {', '.join(TRACKS)}")
        if no_face_warning < 0:
            raise FerhalError(f"--no-face-warning {no_face_warning}: must be 0 (off) or a number of frames")
        self.no_face_warning = no_face_warning
        self._no_face_run = 0  # frames in a row without a face
        self.recognizer = recognizer
        self.source = source
        self.smoother = smoother or ModeFilter()
        self.track = track
        self.tracker = FaceTracker(track)
        self.hidden = 0  # frames with faces, but not the followed one
        self.seq = 0
        self.frames = 0
        self.no_face = 0
        self.errors: Counter[str] = Counter()
        self._done: deque[float] = deque(maxlen=64)  # monotonic times of processed frames
        self._latency: deque[float] = deque(maxlen=64)  # seconds from capture stamp to message ready

    def process(self, frame_msg: Any) -> ExpressionMessage | None:
        """One frame in, the smoothed expression of the tracked face out; None (logged, counted) when
        the frame cannot be read or holds no face."""
        self.frames += 1
        try:
            faces = self.recognizer(frame_msg)
        except FerhalError as exc:
            self.errors[type(exc).__name__] += 1
            log.warning(
                "frame %s from %s dropped: %s",
                getattr(frame_msg, "seq", "?"),
                getattr(frame_msg, "source", "?"),
                exc,
            )
            return None
        self._done.append(time.monotonic())
        i = self.tracker.update([f.box for f in faces], int(frame_msg.width), int(frame_msg.height))
        if not faces:
            self.no_face += 1
            self._no_face_run += 1
            if self.no_face_warning and self._no_face_run == self.no_face_warning:
                log.warning(
                    "no face in %d frames in a row from %s (%dx%d); is a face in view, large enough "
                    "and upright (--detector haar needs at least 60 px)?",
                    self._no_face_run, getattr(frame_msg, "source", "?"), frame_msg.width, frame_msg.height,
                )
            return None
        self._no_face_run = 0
        if i is None:  # the followed face is not seen this frame; others are: wait a few frames for it
            self.hidden += 1
            return None
        if self.tracker.new_track:
            self.smoother.reset()  # a different person: the window holds someone else's categories
        face = faces[i]
        raw = face.category
        smoothed = self.smoother.update(raw)
        if face.votes is not None:
            confidence = face.votes[int(smoothed)] / max(1, sum(face.votes))
        else:
            confidence = face.scores[int(smoothed)]
        msg = ExpressionMessage(
            source=self.source,
            seq=self.seq,
            stamp=int(frame_msg.stamp),
            category=smoothed,
            confidence=confidence,
            votes=face.votes,
            scores=face.scores,
            valence=face.valence,
            arousal=face.arousal,
            face=(int(face.box[0]), int(face.box[1]), int(face.box[2]), int(face.box[3])),
            frame=int(frame_msg.seq),
            raw=raw,
        )
        self.seq = next_seq(self.seq)
        self._latency.append(max(0.0, (now_us() - int(frame_msg.stamp)) / 1e6))
        return msg

    @property
    def fps(self) -> float:
        """Frames processed per second over the recent window."""
        if len(self._done) < 2:
            return 0.0
        span = self._done[-1] - self._done[0]
        return (len(self._done) - 1) / span if span > 0 else 0.0

    @property
    def latency_ms(self) -> float:
        """Mean capture-to-message latency over the recent window, milliseconds."""
        return 1000.0 * sum(self._latency) / len(self._latency) if self._latency else 0.0

    def status_detail(self) -> str:
        """The status line: model (and the categories it can never output), fps, latency, counts."""
        errs = sum(self.errors.values())
        return (
            f"model {model_summary(self.recognizer.model.info)}, {self.fps:.1f} fps, "
            f"latency {self.latency_ms:.0f} ms, frames {self.frames}, no face {self.no_face}, errors {errs}"
        )[:256]


def model_summary(info: ModelInfo) -> str:
    """The model's name and, if any, the ferhal categories it can never output (e.g. Contempt)."""
    missing = never_outputs(info)
    return f"{info.name} (never outputs {', '.join(missing)})" if missing else info.name


def build_parser() -> argparse.ArgumentParser:
    """The ferhal-fer argument parser."""
    p = argparse.ArgumentParser(prog="ferhal-fer", description=__doc__.splitlines()[0])
    p.add_argument(
        "--model", default="default", help="ONNX model file, or 'default' (the shipped mini-Xception)"
    )
    p.add_argument("--input", default="ferhal/frames/esr9", help="frames topic (default %(default)s)")
    p.add_argument(
        "--output",
        "--topic",
        dest="output",
        default="ferhal/expressions/esr9",
        help="expressions topic (default %(default)s)",
    )
    p.add_argument("--source", default=None, help="source name in messages (default: last part of --output)")
    p.add_argument("--node", default="fer", help="node name for ferhal/status/<node> (default %(default)s)")
    p.add_argument("--threads", type=int, default=1, help="onnxruntime and OpenCV threads (default 1)")
    p.add_argument("--window", type=int, default=6, help="smoothing window N (default 6)")
    p.add_argument("--min-count", type=int, default=3, help="smoothing: the mode needs this many (default 3)")
    p.add_argument("--fallback", default="neutral", help="smoothing fallback category (default neutral)")
    p.add_argument(
        "--track",
        choices=TRACKS,
        default="largest",
        help="whom to follow when a face first appears or is lost; then the same face is followed across "
        "frames by box overlap (default largest)",
    )
    p.add_argument(
        "--detector",
        choices=DETECTORS,
        default="yunet",
        help="face detector: yunet (shipped CNN), haar (OpenCV cascade), none (frames are pre-cropped faces) "
        "(default yunet)",
    )
    p.add_argument(
        "--detect-width",
        type=int,
        default=320,
        help="detect on a copy shrunk by a whole factor to at least this width; 0 = full (default 320)",
    )
    p.add_argument(
        "--max-pixels",
        type=max_pixels_arg,
        default=DEFAULT_MAX_PIXELS,
        help="refuse frames of more pixels (width x height) before decoding (default %(default)s)",
    )
    p.add_argument(
        "--no-align",
        dest="align",
        action="store_false",
        help="do not turn tilted faces upright by YuNet's eye landmarks (default: turn them)",
    )
    p.add_argument("--status-interval", type=float, default=2.0,
                   help="seconds between status updates (default 2)")
    p.add_argument("--no-face-warning", type=int, default=30, metavar="N",
                   help="warn (once per run) when N frames in a row hold no face; 0 = never (default 30)")
    add_common_arguments(p)  # --broker, -v/-q, as every bus tool has them
    add_wait_argument(p)
    return finish(p)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ferhal-fer``."""
    args = build_parser().parse_args(argv)
    set_opencv_budget(args.max_pixels)  # before cv2 is imported: OpenCV reads it once
    import cv2

    from .detect import DetectorConfig

    setup_logging(args)
    source = args.source or args.output.rstrip("/").rsplit("/", 1)[-1]
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        check_pattern(args.input)  # checked now, not at the first frame or face
        check_topic(args.output)
        check_source(source)
        if not 0 < args.status_interval < float("inf"):
            raise FerhalError(f"--status-interval {args.status_interval}: must be a finite number of seconds > 0")
        if args.threads < 1:
            raise ConfigError(f"--threads {args.threads}: must be >= 1")
        cv2.setNumThreads(args.threads)
        detector = DetectorConfig(kind=args.detector, detect_width=args.detect_width)
        recognizer = Recognizer.load(args.model, threads=args.threads, detector=detector, align=args.align)
        recognizer.max_pixels = args.max_pixels
        node = FerNode(
            recognizer,
            source=source,
            track=args.track,
            smoother=ModeFilter(args.window, args.min_count, Expression.parse(args.fallback)),
            no_face_warning=args.no_face_warning,
        )
        bus = connect_bus(args.broker, args.node, wait=args.wait, stop=stop, log=log, max_pixels=args.max_pixels)
    except BusError as exc:
        print(f"ferhal-fer: cannot start: {broker_error(exc)}", file=sys.stderr)
        return 1
    except (OSError, ImportError) as exc:  # a file it cannot read: a runtime failure
        print(f"ferhal-fer: cannot start: {exc}", file=sys.stderr)
        return 1
    except FerhalError as exc:  # a bad option, topic, source or model: exit 2, never worth restarting
        print(f"ferhal-fer: cannot start: {exc}", file=sys.stderr)
        return 2
    if bus is None:
        return 0  # stopped while waiting for the broker
    try:
        latest = bus.latest(args.input)
        bus.set_status(State.ONLINE, f"model {model_summary(recognizer.model.info)}, waiting for {args.input}")
        log.info("model %s: %s -> %s", recognizer.model.path, args.input, args.output)
        if never_outputs(recognizer.model.info):
            log.warning(
                "model %s can never output %s: it has no such class",
                recognizer.model.info.name,
                ", ".join(never_outputs(recognizer.model.info)),
            )
        next_status = time.monotonic() + args.status_interval
        while not stop.is_set():
            item = latest.get(timeout=0.5)
            if item is not None:
                _topic, frame_msg = item
                msg = node.process(frame_msg)
                if msg is not None:
                    bus.publish(args.output, msg)
            if time.monotonic() >= next_status:
                bus.set_status(State.ONLINE, node.status_detail())
                next_status = time.monotonic() + args.status_interval
    except Exception as exc:  # the bus itself failed: say so in one line and exit non-zero
        log.error("stopping: %s", exc)
        return 1
    finally:
        bus.close()  # publishes our offline status (a clean disconnect does not fire the will)
    log.info("stopped: %s", node.status_detail())
    return 0


if __name__ == "__main__":
    sys.exit(main())
