"""Keras 2 hdf5 (functional or sequential, channels_last) -> ONNX, with h5py and onnx.helper only."""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ferhal.errors import ModelError

from .descriptor import load_descriptor
from .graph import GraphBuilder, out_size, same_pads
from .metadata import ModelInfo

_ACTIVATIONS = {"relu": "Relu", "sigmoid": "Sigmoid", "tanh": "Tanh", "softmax": "Softmax"}


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file, for provenance."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


class _Converter:
    """Walks the Keras layer list, keeping each tensor's ONNX name and its (C, H, W) shape."""

    def __init__(self, h5: Any, name: str) -> None:
        self.h5 = h5
        self.root = h5["model_weights"] if "model_weights" in h5 else h5
        self.g = GraphBuilder(name)
        self.tensors: dict[str, str] = {}
        self.shapes: dict[str, tuple[int, ...]] = {}
        self.inputs: list[Any] = []

    def weights(self, layer: str) -> dict[str, np.ndarray]:
        """A layer's weights by short name (kernel, bias, gamma, ...), read by the names the file lists."""
        if layer not in self.root:
            return {}
        grp = self.root[layer]
        names = [n.decode() if isinstance(n, bytes) else str(n) for n in grp.attrs.get("weight_names", [])]
        out = {}
        for n in names:
            short = n.rsplit("/", 1)[-1].split(":", 1)[0]
            out[short] = np.asarray(grp[n], dtype=np.float32)
        return out

    def _pads(self, shape: tuple[int, ...], k: tuple[int, int], s: tuple[int, int], padding: str, layer: str):
        if padding == "valid":
            return (0, 0, 0, 0)
        if padding != "same":
            raise ModelError(f"layer {layer}: padding={padding!r} is not supported (valid or same)")
        t, b = same_pads(shape[1], k[0], s[0])
        left, r = same_pads(shape[2], k[1], s[1])
        return (t, left, b, r)

    @staticmethod
    def _spatial(shape, k, s, pads) -> tuple[int, int]:
        return (
            out_size(shape[1], k[0], s[0], pads[0], pads[2]),
            out_size(shape[2], k[1], s[1], pads[1], pads[3]),
        )

    def _activate(self, x: str, act: str, rank: int, layer: str) -> str:
        if act in ("linear", None):
            return x
        if act not in _ACTIVATIONS:
            raise ModelError(
                f"layer {layer}: activation={act!r} is not supported ({', '.join(_ACTIVATIONS)})"
            )
        if act == "softmax":
            return self.g.op("Softmax", [x], f"{layer}.softmax", axis=1 if rank == 4 else -1)
        return self.g.op(_ACTIVATIONS[act], [x], f"{layer}.{act}")

    def layer(self, cls: str, cfg: dict[str, Any], inbound: list[str]) -> None:
        """Translate one Keras layer; its output becomes ``self.tensors[name]``."""
        from onnx import TensorProto, helper

        name = cfg["name"]
        if cfg.get("data_format", "channels_last") != "channels_last":
            raise ModelError(
                f"layer {name}: data_format={cfg['data_format']!r}: only channels_last is supported"
            )
        if cls == "InputLayer":
            shp = cfg.get("batch_input_shape") or cfg.get("batch_shape")
            if not shp or len(shp) != 4 or any(d is None for d in shp[1:]):
                raise ModelError(
                    f"layer {name}: input shape {shp!r}: need [batch, H, W, C] with fixed H, W, C"
                )
            _, h, w, c = shp
            self.inputs.append(helper.make_tensor_value_info("input", TensorProto.FLOAT, ["N", c, h, w]))
            self.g._used.add("input")
            self.tensors[name], self.shapes[name] = "input", (c, h, w)
            return
        x = self.tensors[inbound[0]]
        shape = self.shapes[inbound[0]]
        wts = self.weights(name)
        if cls in ("Conv2D", "SeparableConv2D", "DepthwiseConv2D"):
            k = tuple(cfg["kernel_size"])
            s = tuple(cfg["strides"])
            if tuple(cfg.get("dilation_rate", (1, 1))) != (1, 1) or s[0] != s[1]:
                raise ModelError(f"layer {name}: dilation or unequal strides are not supported")
            pads = self._pads(shape, k, s, cfg["padding"], name)
            bias = wts.get("bias") if cfg.get("use_bias", True) else None
            cin = shape[0]
            if cls == "Conv2D":
                w = wts["kernel"].transpose(3, 2, 0, 1)
                y = self.g.conv(x, w, bias, name, stride=s[0], pads=pads)
                cout = w.shape[0]
            else:
                dk = wts["depthwise_kernel"]  # (kh, kw, cin, multiplier)
                mult = dk.shape[3]
                dw = dk.transpose(2, 3, 0, 1).reshape(cin * mult, 1, k[0], k[1])
                if cls == "DepthwiseConv2D":
                    y = self.g.conv(x, dw, bias, name, stride=s[0], pads=pads, group=cin)
                    cout = cin * mult
                else:
                    y = self.g.conv(x, dw, None, f"{name}.depthwise", stride=s[0], pads=pads, group=cin)
                    pw = wts["pointwise_kernel"].transpose(3, 2, 0, 1)
                    y = self.g.conv(y, pw, bias, f"{name}.pointwise")
                    cout = pw.shape[0]
            hw = self._spatial(shape, k, s, pads)
            y = self._activate(y, cfg.get("activation", "linear"), 4, name)
            out_shape: tuple[int, ...] = (cout, *hw)
        elif cls == "BatchNormalization":
            axis = cfg.get("axis", -1)
            axis = axis[0] if isinstance(axis, list) else axis
            if axis not in (-1, 3) and len(shape) == 3:
                raise ModelError(f"layer {name}: axis={axis}: only the channel axis is supported")
            c = shape[0]
            gamma = (
                wts.get("gamma", np.ones(c, np.float32)) if cfg.get("scale", True) else np.ones(c, np.float32)
            )
            beta = (
                wts.get("beta", np.zeros(c, np.float32))
                if cfg.get("center", True)
                else np.zeros(c, np.float32)
            )
            y = self.g.batchnorm(
                x, gamma, beta, wts["moving_mean"], wts["moving_variance"], cfg.get("epsilon", 1e-3), name
            )
            out_shape = shape
        elif cls == "Activation":
            y = self._activate(x, cfg["activation"], len(shape) + 1, name)
            out_shape = shape
        elif cls in ("MaxPooling2D", "AveragePooling2D"):
            k = tuple(cfg["pool_size"])
            s = tuple(cfg.get("strides") or k)
            pads = self._pads(shape, k, s, cfg["padding"], name)
            op = "MaxPool" if cls == "MaxPooling2D" else "AveragePool"
            extra = {} if op == "MaxPool" else {"count_include_pad": 0}
            y = self.g.op(op, [x], name, kernel_shape=list(k), strides=list(s), pads=list(pads), **extra)
            out_shape = (shape[0], *self._spatial(shape, k, s, pads))
        elif cls == "Add":
            y = self.g.op("Sum", [self.tensors[i] for i in inbound], name)
            out_shape = shape
        elif cls in ("GlobalAveragePooling2D", "GlobalMaxPooling2D"):
            op = "GlobalAveragePool" if cls == "GlobalAveragePooling2D" else "GlobalMaxPool"
            y = self.g.op("Flatten", [self.g.op(op, [x], name)], f"{name}.flatten", axis=1)
            out_shape = (shape[0],)
        elif cls == "Flatten":
            if len(shape) == 3:  # Keras flattens in H, W, C order
                x = self.g.op("Transpose", [x], f"{name}.nhwc", perm=[0, 2, 3, 1])
            y = self.g.op("Flatten", [x], name, axis=1)
            out_shape = (int(np.prod(shape)),)
        elif cls == "Dense":
            y = self.g.op("MatMul", [x, self.g.weight(f"{name}.kernel", wts["kernel"])], name)
            if cfg.get("use_bias", True):
                y = self.g.op("Add", [y, self.g.weight(f"{name}.bias", wts["bias"])], f"{name}.bias_add")
            y = self._activate(y, cfg.get("activation", "linear"), 2, name)
            out_shape = (wts["kernel"].shape[1],)
        elif cls == "Dropout":
            y, out_shape = x, shape
        else:
            raise ModelError(f"layer {name}: Keras layer type {cls!r} is not supported by convert-keras")
        self.tensors[name], self.shapes[name] = y, out_shape


def _layers(config: dict[str, Any]) -> tuple[list[tuple[str, dict, list[str]]], str]:
    """(class, config, inbound layer names) per layer, in file order, and the output layer's name."""
    cls, cfg = config["class_name"], config["config"]
    layers = cfg["layers"] if isinstance(cfg, dict) else cfg
    out: list[tuple[str, dict, list[str]]] = []
    if cls == "Sequential":
        prev = None
        first = layers[0]
        shp = first["config"].get("batch_input_shape")
        if shp and first["class_name"] != "InputLayer":  # an explicit InputLayer is the input itself
            out.append(("InputLayer", {"name": "input_1", "batch_input_shape": shp}, []))
            prev = "input_1"
        for layer in layers:
            if layer["class_name"] == "InputLayer":
                out.append(("InputLayer", layer["config"], []))
            else:
                out.append((layer["class_name"], layer["config"], [prev] if prev else []))
            prev = layer["config"]["name"]
        return out, prev or ""
    for layer in layers:
        nodes = layer.get("inbound_nodes") or []
        if len(nodes) > 1:
            raise ModelError(f"layer {layer['config']['name']}: shared layers are not supported")
        inbound = [n[0] for n in nodes[0]] if nodes else []
        out.append((layer["class_name"], layer["config"], inbound))
    outputs = cfg["output_layers"]
    if len(outputs) != 1:
        raise ModelError(f"model has {len(outputs)} outputs; convert-keras supports one")
    return out, outputs[0][0]


def convert_keras(hdf5: str | Path, descriptor: str = "mini_xception", progress: bool = True) -> Any:
    """Convert a Keras 2 hdf5 model to an ONNX ModelProto carrying ferhal metadata from ``descriptor``."""
    import h5py
    from onnx import TensorProto, helper
    from tqdm import tqdm

    path = Path(hdf5)
    try:
        h5 = h5py.File(path, "r")
    except OSError as exc:
        raise ModelError(f"{path}: cannot read as hdf5: {exc}") from None
    with h5:
        raw = h5.attrs.get("model_config")
        if raw is None:
            raise ModelError(f"{path}: no model_config attribute: not a whole Keras model (weights only?)")
        config = json.loads(raw.decode() if isinstance(raw, bytes) else raw)
        layers, output = _layers(config)
        info = load_descriptor(descriptor, scores="scores")
        conv = _Converter(h5, info.name)
        for cls, cfg, inbound in tqdm(
            layers, desc=f"convert {path.name}", unit="layer", file=sys.stderr, disable=not progress
        ):
            conv.layer(cls, cfg, inbound)
        keras_version = h5.attrs.get("keras_version", b"?")
    final = conv.g.op("Identity", [conv.tensors[output]], "scores")
    n_out = conv.shapes[output][0]
    if n_out != len(info.labels):
        raise ModelError(
            f"{path}: the model has {n_out} outputs but the descriptor lists {len(info.labels)} labels"
        )
    props = _provenance(info, path, keras_version)
    outputs = [helper.make_tensor_value_info(final, TensorProto.FLOAT, ["N", n_out])]
    return conv.g.model(
        conv.inputs,
        outputs,
        props.to_props(),
        doc=f"{info.name}, converted from {path.name} by ferhal-model convert-keras",
    )


def _provenance(info: ModelInfo, path: Path, keras_version: Any) -> ModelInfo:
    from dataclasses import replace

    from ferhal import __version__

    extra = dict(info.extra)
    actual = sha256_file(path)
    if extra.get("source_sha256") and extra["source_sha256"] != actual:
        print(
            f"warning: {path.name} sha256 {actual} differs from the descriptor's {extra['source_sha256']}; "
            "not claiming the descriptor's source package",
            file=sys.stderr,
        )
        extra["source_package"] = "unknown"
        extra["source"] = path.name
    extra["source_sha256"] = actual
    extra["source_file"] = path.name
    extra["keras_version"] = (
        keras_version.decode() if isinstance(keras_version, bytes) else str(keras_version)
    )
    extra["converter"] = f"ferhal-model convert-keras (ferhal {__version__})"
    return replace(info, extra=extra)
