"""Load an ONNX FER model with its ferhal metadata and run batches of prepared crops through onnxruntime."""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ferhal.errors import ModelError

from .metadata import ModelInfo, never_outputs

DEFAULT_MODEL = "mini_xception.onnx"


def default_model_path() -> Path:
    """The mini-Xception ONNX file shipped with ferhal."""
    return Path(str(resources.files("ferhal.fer").joinpath("models", DEFAULT_MODEL)))


def resolve(name: str | Path) -> Path:
    """``"default"`` -> the shipped model; anything else is a path."""
    return default_model_path() if str(name) == "default" else Path(name)


@dataclass
class ModelOutputs:
    """Raw outputs for a batch: scores (N, heads, K) and affect (N, heads, A) or None."""

    scores: np.ndarray
    affect: np.ndarray | None


class Model:
    """An onnxruntime session plus the ModelInfo that says how to feed it and read it."""

    def __init__(self, path: Path, session: Any, info: ModelInfo) -> None:
        self.path = path
        self.session = session
        self.info = info
        self.input_name = info.input or session.get_inputs()[0].name
        self._check_io()

    def _check_io(self) -> None:
        info = self.info
        ins = {i.name: i for i in self.session.get_inputs()}
        outs = {o.name: o for o in self.session.get_outputs()}
        if self.input_name not in ins:
            raise ModelError(
                f"{self.path}: ferhal.input={self.input_name!r} is not an input of the graph "
                f"(inputs: {', '.join(ins)})"
            )
        shape = ins[self.input_name].shape
        w, h = info.input_size
        want = [info.channels, h, w] if info.layout == "nchw" else [h, w, info.channels]
        fixed = [d if isinstance(d, int) else None for d in shape[1:]]
        if len(shape) != 4 or any(f is not None and f != e for f, e in zip(fixed, want, strict=True)):
            raise ModelError(
                f"{self.path}: input {self.input_name!r} has shape {shape}, but the metadata "
                f"says {info.layout} {want} (ferhal.input_size, ferhal.color, ferhal.layout)"
            )
        for key, name in (("scores", info.scores), ("affect", info.affect)):
            if name and name not in outs:
                raise ModelError(
                    f"{self.path}: ferhal.{key}={name!r} is not an output of the graph "
                    f"(outputs: {', '.join(outs)})"
                )

    def run(self, batch: np.ndarray) -> ModelOutputs:
        """Run prepared inputs (N, ...) in one call; outputs are reshaped to (N, heads, ...)."""
        names = [self.info.scores] + ([self.info.affect] if self.info.affect else [])
        try:
            res = self.session.run(names, {self.input_name: batch})
        except Exception as exc:  # onnxruntime raises its own exception types
            raise ModelError(f"{self.path}: inference failed: {exc}") from None
        n, heads, k = batch.shape[0], self.info.heads, len(self.info.labels)
        scores = np.asarray(res[0], dtype=np.float32)
        if scores.size != n * heads * k:
            raise ModelError(
                f"{self.path}: output {self.info.scores!r} has shape {scores.shape}, expected "
                f"{n}x{heads}x{k} (batch x ferhal.heads x labels)"
            )
        affect = None
        if self.info.affect:
            a = np.asarray(res[1], dtype=np.float32)
            if a.size != n * heads * len(self.info.affect_labels):
                raise ModelError(
                    f"{self.path}: output {self.info.affect!r} has shape {a.shape}, expected "
                    f"{n}x{heads}x{len(self.info.affect_labels)}"
                )
            affect = a.reshape(n, heads, -1)
        return ModelOutputs(scores.reshape(n, heads, k), affect)


def session_options(threads: int = 1) -> Any:
    """onnxruntime options: ``threads`` intra-op threads, one inter-op thread, no spinning."""
    import onnxruntime as ort

    if threads < 1:
        raise ModelError(f"threads={threads}: must be >= 1")
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    so.log_severity_level = 3
    return so


def load_model(name: str | Path = "default", threads: int = 1) -> Model:
    """Open an ONNX FER model; ModelError if it is missing, not ONNX, or has no ferhal metadata."""
    import onnxruntime as ort

    path = resolve(name)
    if not path.is_file():
        raise ModelError(f"model {str(name)!r}: no such file {path}")
    options = session_options(threads)  # a bad thread count is the caller's error, not the file's
    try:
        sess = ort.InferenceSession(str(path), sess_options=options, providers=["CPUExecutionProvider"])
    except Exception as exc:
        raise ModelError(f"model {path}: onnxruntime cannot load it: {exc}") from None
    props = dict(sess.get_modelmeta().custom_metadata_map)
    return Model(path, sess, ModelInfo.from_props(props, where=f"model {path}"))


def describe(model: Model) -> str:
    """A human-readable summary of a model: the metadata plus the graph's inputs and outputs."""
    info = model.info
    a = info.scaling()
    rows = [
        ("model", str(model.path)),
        ("name", info.name),
        (
            "labels",
            ", ".join(
                f"{lab}->{cat.name.lower()}" for lab, cat in zip(info.labels, info.categories, strict=True)
            ),
        ),
    ]
    missing = never_outputs(info)
    if missing:
        note = "(no class of this model maps to it: it can never output it)"
        rows.append(("never outputs", f"{', '.join(missing)} {note}"))
    rows += [
        ("input", f"{model.input_name} {info.layout} {info.input_size[0]}x{info.input_size[1]} {info.color}"),
        ("scale", f"{info.scale}  (= {a.a:.8g}*x + {a.b:.8g})"),
        ("heads", str(info.heads)),
        ("scores", f"{info.scores} ({info.scores_kind})"),
        (
            "affect",
            f"{info.affect} ({','.join(info.affect_labels)}), arousal {info.arousal}"
            if info.affect
            else "none",
        ),
        ("crop", _crop_text(info)),
    ]
    rows += sorted(info.extra.items())
    rows += [("graph in", f"{i.name} {i.shape} {i.type}") for i in model.session.get_inputs()]
    rows += [("graph out", f"{o.name} {o.shape} {o.type}") for o in model.session.get_outputs()]
    width = max(len(k) for k, _ in rows) + 2
    return "\n".join(f"{k:<{width}}{v}" for k, v in rows)


def _crop_text(info: ModelInfo) -> str:
    square = "yes" if info.crop_square else "no"
    if info.crop_margin is None:
        return f"pad {info.crop_pad} px, square {square}, grow {info.crop_grow} px (pixel metadata)"
    return f"square {square}, margin {info.crop_margin:g} of the box side per side, clamped to the image"
