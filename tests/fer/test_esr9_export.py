"""export-esr9 on made-up weights of the real shapes and key names, checked against a torch forward pass."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from ferhal.errors import ModelError
from ferhal.fer.esr9_export import (
    BASE_FILE,
    BASE_LAYERS,
    BRANCH_FILE,
    BRANCH_LAYERS,
    expected_shapes,
    export_esr9,
)
from ferhal.fer.metadata import ModelInfo

torch = pytest.importorskip(
    "torch", reason="torch is the optional extra ferhal[torch]; needed to make .pt files"
)
F = torch.nn.functional

REAL_DIR = Path(
    os.environ.get(
        "FERHAL_ESR9_DIR", Path(__file__).resolve().parents[2] / ".." / "shared" / "models" / "esr9"
    )
)


def _made_up(shapes: dict[str, tuple[int, ...]], gen: torch.Generator) -> dict[str, torch.Tensor]:
    sd: dict[str, torch.Tensor] = {}
    for key, shape in shapes.items():
        if key.endswith("running_var"):
            t = torch.rand(shape, generator=gen) + 0.5
        elif key.endswith("weight") and len(shape) > 1:
            fan_in = int(np.prod(shape[1:]))
            t = torch.randn(shape, generator=gen) * (2.0 / fan_in) ** 0.5
        elif key.startswith("bn") and key.endswith("weight"):
            t = torch.rand(shape, generator=gen) + 0.5
        else:
            t = torch.randn(shape, generator=gen) * 0.1
        sd[key] = t
    for key in list(sd):
        if key.endswith("running_mean"):
            sd[key.replace("running_mean", "num_batches_tracked")] = torch.tensor(1000)
    return sd


def _write(folder: Path, n_branches: int = 9, base: bool = True) -> tuple[dict, list[dict]]:
    gen = torch.Generator().manual_seed(3)
    base_sd = _made_up(expected_shapes(BASE_LAYERS, False), gen)
    if base:
        torch.save(base_sd, folder / BASE_FILE, _use_new_zipfile_serialization=False)
    branches = []
    for i in range(1, n_branches + 1):
        sd = _made_up(expected_shapes(BRANCH_LAYERS, True), gen)
        torch.save(sd, folder / BRANCH_FILE.format(i))
        branches.append(sd)
    return base_sd, branches


def _block(x, sd, layers):
    for n, _co, _ci, _k, pad, pool in layers:
        x = F.conv2d(x, sd[f"conv{n}.weight"], sd[f"conv{n}.bias"], padding=pad)
        x = F.batch_norm(
            x,
            sd[f"bn{n}.running_mean"],
            sd[f"bn{n}.running_var"],
            sd[f"bn{n}.weight"],
            sd[f"bn{n}.bias"],
            training=False,
            eps=1e-5,
        )
        x = F.relu(x)
        if pool:
            x = F.max_pool2d(x, 2, 2)
    return x


def torch_forward(base, branches, x):
    """ESR-9 as docs/HARDWARE.md §4 describes it, in torch, independent of the exporter."""
    with torch.no_grad():
        shared = _block(x, base, BASE_LAYERS)
        logits, affect = [], []
        for sd in branches:
            y = F.adaptive_avg_pool2d(_block(shared, sd, BRANCH_LAYERS), 1).flatten(1)
            emo = F.linear(y, sd["fc.weight"], sd["fc.bias"])
            logits.append(emo)
            affect.append(F.linear(F.relu(emo), sd["fc_dimensional.weight"], sd["fc_dimensional.bias"]))
        return torch.stack(logits, 1).numpy(), torch.stack(affect, 1).numpy()


@pytest.fixture(scope="module")
def esr9(tmp_path_factory):
    folder = tmp_path_factory.mktemp("esr9")
    base, branches = _write(folder)
    out = folder / "esr9.onnx"
    onnx.save(export_esr9(folder, progress=False), str(out))
    return out, base, branches


def test_export_matches_torch_forward(esr9):
    path, base, branches = esr9
    x = torch.rand((2, 3, 96, 96), generator=torch.Generator().manual_seed(5))
    want_l, want_a = torch_forward(base, branches, x)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got_l, got_a = sess.run(["logits", "affect"], {"input": x.numpy()})
    assert got_l.shape == (2, 9, 8) and got_a.shape == (2, 9, 2)
    np.testing.assert_allclose(got_l, want_l, atol=1e-4, rtol=1e-4)
    np.testing.assert_allclose(got_a, want_a, atol=1e-4, rtol=1e-4)
    assert not np.allclose(want_l[:, 0], want_l[:, 1])  # the branches really differ


def test_export_metadata(esr9):
    props = {p.key: p.value for p in onnx.load(str(esr9[0])).metadata_props}
    info = ModelInfo.from_props(props)
    assert info.heads == 9 and info.color == "bgr" and info.input_size == (96, 96)
    assert info.affect == "affect" and info.affect_labels == ("valence", "arousal")
    assert info.scaling()(255.0) == pytest.approx(1.0)


def test_missing_branch_and_wrong_shape_are_model_errors(tmp_path):
    _write(tmp_path, n_branches=8)
    with pytest.raises(ModelError, match="Net-Branch_9.pt"):
        export_esr9(tmp_path, progress=False)
    sd = _made_up(expected_shapes(BRANCH_LAYERS, True), torch.Generator().manual_seed(1))
    sd["fc.weight"] = torch.zeros(7, 512)
    torch.save(sd, tmp_path / BRANCH_FILE.format(9))
    with pytest.raises(ModelError, match=r"fc.weight has shape \(7, 512\), expected \(8, 512\)"):
        export_esr9(tmp_path, progress=False)


@pytest.mark.skipif(not (REAL_DIR / BASE_FILE).is_file(), reason=f"real ESR-9 base weights not at {REAL_DIR}")
def test_real_base_file_loads_and_exports(tmp_path):
    """The real legacy-pickle base file, with made-up branches, exports and matches torch."""
    (tmp_path / BASE_FILE).symlink_to((REAL_DIR / BASE_FILE).resolve())
    _, branches = _write(tmp_path, base=False)
    base = torch.load(str(REAL_DIR / BASE_FILE), map_location="cpu", weights_only=True)
    out = tmp_path / "esr9.onnx"
    onnx.save(export_esr9(tmp_path, progress=False), str(out))
    x = torch.rand((1, 3, 96, 96), generator=torch.Generator().manual_seed(9))
    want_l, _ = torch_forward(base, branches, x)
    got_l = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"]).run(
        ["logits"], {"input": x.numpy()}
    )[0]
    np.testing.assert_allclose(got_l, want_l, atol=1e-4, rtol=1e-4)


def test_recognizer_with_the_exported_ensemble(esr9, faces_dir):
    """Votes and mean affect from the recogniser equal the docs/HARDWARE.md §4 rules applied to torch's outputs."""
    import cv2

    from ferhal.fer import Recognizer
    from ferhal.fer.crop import prepare
    from ferhal.fer.images import from_array

    path, base, branches = esr9
    rec = Recognizer.load(path)
    img = cv2.imread(str(faces_dir / "astronaut.png"))
    (face,) = rec(img)
    batch, kept = prepare(from_array(img), [face.box], rec.model.info)
    logits, affect = torch_forward(base, branches, torch.from_numpy(batch))
    counts = np.bincount(logits[0].argmax(axis=1), minlength=8)
    assert face.votes == tuple(int(c) for c in counts) and sum(face.votes) == 9
    assert int(face.category) == int(np.argmax(counts))
    assert face.confidence == pytest.approx(counts.max() / 9)
    assert face.valence == pytest.approx(np.clip(affect[0, :, 0], -1, 1).mean(), abs=1e-4)
    assert face.arousal == pytest.approx(np.clip((affect[0, :, 1] + 1) / 2, 0, 1).mean(), abs=1e-4)
