"""ESR-9's original PyTorch weights (shared base + nine branches) -> one ONNX graph with nine heads.

torch is used only to read the .pt state dicts (the base file is the legacy pre-zip pickle format);
the graph itself is built from the numpy weights with onnx.helper (docs/HARDWARE.md §4).
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ferhal.errors import ModelError

from .descriptor import load_descriptor
from .graph import GraphBuilder
from .keras_convert import sha256_file

BASE_FILE = "Net-Base-Shared_Representations.pt"
BRANCH_FILE = "Net-Branch_{}.pt"
BN_EPS = 1e-5

# (layer, out channels, in channels, kernel, padding, max-pool 2x2 after it)
BASE_LAYERS = (
    ("1", 64, 3, 5, 0, False),
    ("2", 128, 64, 3, 0, True),
    ("3", 128, 128, 3, 0, False),
    ("4", 128, 128, 3, 0, True),
)
BRANCH_LAYERS = (
    ("1", 128, 128, 3, 0, False),
    ("2", 256, 128, 3, 0, True),
    ("3", 256, 256, 3, 0, False),
    ("4", 512, 256, 3, 1, False),
)
FC_SHAPES = {
    "fc.weight": (8, 512),
    "fc.bias": (8,),
    "fc_dimensional.weight": (2, 8),
    "fc_dimensional.bias": (2,),
}


def expected_shapes(layers: tuple, with_fc: bool) -> dict[str, tuple[int, ...]]:
    """Every state-dict key ferhal reads and its shape (``num_batches_tracked`` is ignored)."""
    out: dict[str, tuple[int, ...]] = {}
    for n, cout, cin, k, _pad, _pool in layers:
        out[f"conv{n}.weight"] = (cout, cin, k, k)
        out[f"conv{n}.bias"] = (cout,)
        for p in ("weight", "bias", "running_mean", "running_var"):
            out[f"bn{n}.{p}"] = (cout,)
    if with_fc:
        out.update(FC_SHAPES)
    return out


def load_state(path: Path, shapes: dict[str, tuple[int, ...]]) -> dict[str, np.ndarray]:
    """Read one .pt state dict into float32 numpy arrays, checking every key and shape."""
    try:
        import torch
    except ImportError:
        raise ModelError("export-esr9 needs torch to read .pt files: pip install 'ferhal[torch]'") from None
    if not path.is_file():
        raise ModelError(f"{path}: missing (ESR-9 needs {BASE_FILE} and {BRANCH_FILE.format('1..9')})")
    try:
        obj = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ModelError(f"{path}: torch.load cannot read it as a state dict: {exc}") from None
    if hasattr(obj, "state_dict"):
        obj = obj.state_dict()
    if not isinstance(obj, dict):
        raise ModelError(f"{path}: holds a {type(obj).__name__}, expected a state dict")
    out = {}
    for key, shape in shapes.items():
        if key not in obj:
            raise ModelError(f"{path}: key {key!r} is missing (expected shape {shape})")
        arr = obj[key].detach().cpu().numpy().astype(np.float32)
        if arr.shape != shape:
            raise ModelError(f"{path}: {key} has shape {arr.shape}, expected {shape}")
        out[key] = arr
    return out


def _stack(g: GraphBuilder, x: str, w: dict[str, np.ndarray], layers: tuple, prefix: str) -> str:
    for n, _cout, _cin, _k, pad, pool in layers:
        x = g.conv(x, w[f"conv{n}.weight"], w[f"conv{n}.bias"], f"{prefix}.conv{n}", pads=(pad,) * 4)
        x = g.batchnorm(
            x,
            w[f"bn{n}.weight"],
            w[f"bn{n}.bias"],
            w[f"bn{n}.running_mean"],
            w[f"bn{n}.running_var"],
            BN_EPS,
            f"{prefix}.bn{n}",
        )
        x = g.op("Relu", [x], f"{prefix}.relu{n}")
        if pool:
            x = g.op("MaxPool", [x], f"{prefix}.pool{n}", kernel_shape=[2, 2], strides=[2, 2])
    return x


def build_esr9(
    base: dict[str, np.ndarray], branches: list[dict[str, np.ndarray]], props: dict[str, str]
) -> Any:
    """The ONNX graph: input (N,3,96,96) BGR in [0,1] -> logits (N,H,8), affect (N,H,2) [valence, arousal]."""
    from onnx import TensorProto, helper

    g = GraphBuilder("esr9")
    g._used.add("input")
    shared = _stack(g, "input", base, BASE_LAYERS, "base")
    axes = g.weight("axes1", np.array([1], dtype=np.int64), dtype=np.int64)
    logits, affect = [], []
    for i, w in enumerate(branches, start=1):
        p = f"branch{i}"
        x = _stack(g, shared, w, BRANCH_LAYERS, p)
        x = g.op("Flatten", [g.op("GlobalAveragePool", [x], f"{p}.gap")], f"{p}.flatten", axis=1)
        emo = g.op(
            "Gemm",
            [x, g.weight(f"{p}.fc.weight", w["fc.weight"]), g.weight(f"{p}.fc.bias", w["fc.bias"])],
            f"{p}.fc",
            transB=1,
        )
        va = g.op(
            "Gemm",
            [
                g.op("Relu", [emo], f"{p}.fc_relu"),
                g.weight(f"{p}.fc_dimensional.weight", w["fc_dimensional.weight"]),
                g.weight(f"{p}.fc_dimensional.bias", w["fc_dimensional.bias"]),
            ],
            f"{p}.fc_dimensional",
            transB=1,
        )
        logits.append(g.op("Unsqueeze", [emo, axes], f"{p}.logits"))
        affect.append(g.op("Unsqueeze", [va, axes], f"{p}.affect"))
    g._used.discard("logits")
    g._used.discard("affect")
    out_l = g.op("Concat", logits, "logits", axis=1)
    out_a = g.op("Concat", affect, "affect", axis=1)
    n = len(branches)
    return g.model(
        [helper.make_tensor_value_info("input", TensorProto.FLOAT, ["N", 3, 96, 96])],
        [
            helper.make_tensor_value_info(out_l, TensorProto.FLOAT, ["N", n, 8]),
            helper.make_tensor_value_info(out_a, TensorProto.FLOAT, ["N", n, 2]),
        ],
        props,
        doc=f"ESR-{n} (Siqueira et al., AAAI 2020), exported by ferhal-model export-esr9",
    )


def export_esr9(folder: Path, branches: int = 9, progress: bool = True) -> Any:
    """Read the base and ``branches`` branch files from ``folder`` and build the ONNX model."""
    from tqdm import tqdm

    from ferhal import __version__

    folder = Path(folder)
    if not folder.is_dir():
        raise ModelError(f"{folder}: not a folder (expected the ESR-9 weights folder)")
    files = [folder / BASE_FILE] + [folder / BRANCH_FILE.format(i) for i in range(1, branches + 1)]
    missing = [f.name for f in files if not f.is_file()]
    if missing:
        raise ModelError(f"{folder}: missing {', '.join(missing)}")
    states = []
    for i, f in enumerate(
        tqdm(files, desc="export esr9", unit="file", file=sys.stderr, disable=not progress)
    ):
        states.append(load_state(f, expected_shapes(BASE_LAYERS if i == 0 else BRANCH_LAYERS, with_fc=i > 0)))
    info = load_descriptor("esr9", scores="logits", affect="affect", heads=branches, name=f"esr{branches}")
    extra = dict(info.extra)
    extra["source_sha256"] = ",".join(f"{f.name}:{sha256_file(f)}" for f in files)
    extra["converter"] = f"ferhal-model export-esr9 (ferhal {__version__})"
    info = replace(info, extra=extra)
    return build_esr9(states[0], states[1:], info.to_props())
