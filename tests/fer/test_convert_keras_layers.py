"""convert-keras on small hand-made Keras 2 hdf5 files: Sequential models, Flatten/Dense/Dropout/DepthwiseConv2D
checked against numpy, and a one-line ModelError for every model it cannot convert."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
import pytest

from ferhal.errors import ModelError
from ferhal.fer.keras_convert import convert_keras

LABELS = 7  # the mini_xception descriptor's labels (angry ... neutral)


def _write(path: Path, config: dict[str, Any] | None, weights: dict[str, dict[str, np.ndarray]]) -> Path:
    """A Keras 2 style hdf5: model_config JSON, and model_weights/<layer>/<layer>/<short>:0 datasets."""
    import h5py

    with h5py.File(path, "w") as h5:
        if config is not None:
            h5.attrs["model_config"] = json.dumps(config)
        h5.attrs["keras_version"] = b"2.2.4"
        root = h5.create_group("model_weights")
        for layer, ws in weights.items():
            grp = root.create_group(layer)
            names = []
            for short, arr in ws.items():
                n = f"{layer}/{short}:0"
                grp.create_dataset(n, data=arr)
                names.append(n.encode())
            grp.attrs["weight_names"] = names
    return path


def _run(model: Any, x_nhwc: np.ndarray) -> np.ndarray:
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    return sess.run(["scores"], {"input": x_nhwc.transpose(0, 3, 1, 2).astype(np.float32)})[0]


def _softmax(z: np.ndarray) -> np.ndarray:
    e = np.exp(z - z.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


def _seq(layers: list[dict[str, Any]]) -> dict[str, Any]:
    return {"class_name": "Sequential", "config": {"name": "seq", "layers": layers}}


def _func(layers: list[dict[str, Any]], outputs: list[list[Any]]) -> dict[str, Any]:
    return {"class_name": "Model", "config": {"name": "m", "layers": layers, "output_layers": outputs,
                                              "input_layers": [["in", 0, 0]]}}


def _lay(cls: str, name: str, inbound: list[str], **cfg: Any) -> dict[str, Any]:
    nodes = [[[i, 0, 0, {}] for i in inbound]] if inbound else []
    return {"class_name": cls, "config": {"name": name, **cfg}, "inbound_nodes": nodes}


def test_sequential_flatten_dense_dropout_matches_numpy_in_keras_hwc_order(tmp_path: Path,
                                                                           capsys: pytest.CaptureFixture[str]) -> None:
    rng = np.random.default_rng(3)
    kernel = rng.normal(size=(2 * 3 * 2, LABELS)).astype(np.float32)
    bias = rng.normal(size=LABELS).astype(np.float32)
    cfg = _seq([
        {"class_name": "Flatten", "config": {"name": "flat", "batch_input_shape": [None, 2, 3, 2]}},
        {"class_name": "Dropout", "config": {"name": "drop", "rate": 0.5}},
        {"class_name": "Dense", "config": {"name": "dense", "activation": "softmax", "use_bias": True}},
    ])
    path = _write(tmp_path / "seq.h5", cfg, {"dense": {"kernel": kernel, "bias": bias}})
    model = convert_keras(path, progress=False)
    x = rng.uniform(-1, 1, size=(2, 2, 3, 2)).astype(np.float32)
    want = _softmax(x.reshape(2, -1) @ kernel + bias)  # Keras flattens H, W, C
    got = _run(model, x)
    np.testing.assert_allclose(got, want, atol=1e-5)
    assert not np.allclose(got[0], got[1])
    props = {p.key: p.value for p in model.metadata_props}
    assert props["ferhal.keras_version"] == "2.2.4" and props["ferhal.source_file"] == "seq.h5"
    # not the descriptor's published file: the converter says so and does not claim its source package
    err = capsys.readouterr().err
    assert "warning: seq.h5 sha256" in err and "not claiming the descriptor's source package" in err
    assert props["ferhal.source_package"] == "unknown" and props["ferhal.source"] == "seq.h5"


def test_sequential_with_an_input_layer_and_depthwise_conv(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    dk = rng.normal(size=(1, 1, 2, 1)).astype(np.float32)  # (kh, kw, cin, multiplier)
    kernel = rng.normal(size=(2, LABELS)).astype(np.float32)
    cfg = _seq([
        {"class_name": "InputLayer", "config": {"name": "in", "batch_input_shape": [None, 3, 3, 2]}},
        {"class_name": "DepthwiseConv2D", "config": {"name": "dw", "kernel_size": [1, 1], "strides": [1, 1],
                                                     "padding": "valid", "use_bias": False}},
        {"class_name": "GlobalAveragePooling2D", "config": {"name": "gap"}},
        {"class_name": "Dense", "config": {"name": "dense", "use_bias": False}},
    ])
    path = _write(tmp_path / "dw.h5", cfg, {"dw": {"depthwise_kernel": dk}, "dense": {"kernel": kernel}})
    x = rng.uniform(-1, 1, size=(1, 3, 3, 2)).astype(np.float32)
    want = (x.mean(axis=(1, 2)) * dk[0, 0, :, 0]) @ kernel
    np.testing.assert_allclose(_run(convert_keras(path, progress=False), x), want, atol=1e-5)


def _input(shape: list[Any] | None = None) -> dict[str, Any]:
    return _lay("InputLayer", "in", [], batch_input_shape=shape or [None, 4, 4, 1])


CONV = {"kernel_size": [1, 1], "strides": [1, 1], "padding": "valid"}


@pytest.mark.parametrize(("layers", "outputs", "message"), [
    ([_input([None, None, 4, 1])], [["in", 0, 0]],
     "layer in: input shape [None, None, 4, 1]: need [batch, H, W, C] with fixed H, W, C"),
    ([_input(), _lay("Conv2D", "c", ["in"], data_format="channels_first", **CONV)], [["c", 0, 0]],
     "layer c: data_format='channels_first': only channels_last is supported"),
    ([_input(), _lay("Conv2D", "c", ["in"], **{**CONV, "dilation_rate": [2, 2]})], [["c", 0, 0]],
     "layer c: dilation or unequal strides are not supported"),
    ([_input(), _lay("Conv2D", "c", ["in"], **{**CONV, "padding": "causal"})], [["c", 0, 0]],
     "layer c: padding='causal' is not supported (valid or same)"),
    ([_input(), _lay("Activation", "a", ["in"], activation="gelu")], [["a", 0, 0]],
     "layer a: activation='gelu' is not supported ("),
    ([_input(), _lay("BatchNormalization", "bn", ["in"], axis=1)], [["bn", 0, 0]],
     "layer bn: axis=1: only the channel axis is supported"),
    ([_input(), _lay("LSTM", "r", ["in"])], [["r", 0, 0]],
     "layer r: Keras layer type 'LSTM' is not supported by convert-keras"),
    ([_input(), {**_lay("Flatten", "f", ["in"]), "inbound_nodes": [[["in", 0, 0, {}]], [["in", 0, 0, {}]]]}],
     [["f", 0, 0]], "layer f: shared layers are not supported"),
    ([_input(), _lay("Flatten", "f", ["in"])], [["f", 0, 0], ["in", 0, 0]],
     "model has 2 outputs; convert-keras supports one"),
    ([_input(), _lay("Flatten", "f", ["in"])], [["f", 0, 0]],
     "the model has 16 outputs but the descriptor lists 7 labels"),
])
def test_unsupported_models_are_one_line_model_errors(tmp_path: Path, layers: list[dict[str, Any]],
                                                      outputs: list[list[Any]], message: str) -> None:
    path = _write(tmp_path / "bad.h5", _func(layers, outputs), {})
    with pytest.raises(ModelError) as exc:
        convert_keras(path, progress=False)
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_a_weights_only_file_is_named(tmp_path: Path) -> None:
    path = _write(tmp_path / "weights.h5", None, {"dense": {"kernel": np.zeros((2, 7), np.float32)}})
    with pytest.raises(ModelError) as exc:
        convert_keras(path, progress=False)
    assert str(exc.value) == f"{path}: no model_config attribute: not a whole Keras model (weights only?)"
