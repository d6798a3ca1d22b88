"""A small ONNX graph builder over ``onnx.helper``: named nodes and float32 initializers, nothing more."""

from __future__ import annotations

from typing import Any

import numpy as np

OPSET = 17
IR_VERSION = 8  # readable by onnxruntime >= 1.14


class GraphBuilder:
    """Collects nodes and weights, hands out unique tensor names, and makes the ModelProto."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.nodes: list[Any] = []
        self.inits: list[Any] = []
        self._used: set[str] = set()

    def fresh(self, base: str) -> str:
        """A tensor name not used yet, derived from ``base``."""
        name, i = base, 1
        while name in self._used:
            i += 1
            name = f"{base}_{i}"
        self._used.add(name)
        return name

    def weight(self, name: str, array: np.ndarray, dtype: Any = np.float32) -> str:
        """Add an initializer and return its name."""
        from onnx import numpy_helper

        tname = self.fresh(name)
        self.inits.append(numpy_helper.from_array(np.ascontiguousarray(array, dtype=dtype), tname))
        return tname

    def op(self, op_type: str, inputs: list[str], name: str, **attrs: Any) -> str:
        """Add one node with one output and return the output's name."""
        from onnx import helper

        out = self.fresh(name)
        self.nodes.append(helper.make_node(op_type, inputs, [out], name=out, **attrs))
        return out

    def conv(
        self,
        x: str,
        w: np.ndarray,
        b: np.ndarray | None,
        name: str,
        *,
        stride: int = 1,
        pads: tuple[int, int, int, int] = (0, 0, 0, 0),
        group: int = 1,
    ) -> str:
        """Conv with an OIHW weight; ``pads`` is (top, left, bottom, right) as ONNX wants."""
        ins = [x, self.weight(f"{name}.weight", w)]
        if b is not None:
            ins.append(self.weight(f"{name}.bias", b))
        return self.op(
            "Conv",
            ins,
            name,
            kernel_shape=list(w.shape[2:]),
            strides=[stride, stride],
            pads=list(pads),
            group=group,
        )

    def batchnorm(
        self,
        x: str,
        gamma: np.ndarray,
        beta: np.ndarray,
        mean: np.ndarray,
        var: np.ndarray,
        eps: float,
        name: str,
    ) -> str:
        """Inference-mode BatchNormalization."""
        ins = [x] + [
            self.weight(f"{name}.{k}", v)
            for k, v in (("scale", gamma), ("bias", beta), ("mean", mean), ("var", var))
        ]
        return self.op("BatchNormalization", ins, name, epsilon=float(eps))

    def model(self, inputs: list[Any], outputs: list[Any], props: dict[str, str], doc: str = "") -> Any:
        """The checked ModelProto, with ``props`` as metadata_props."""
        import onnx
        from onnx import helper

        graph = helper.make_graph(self.nodes, self.name, inputs, outputs, initializer=self.inits)
        model = helper.make_model(
            graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="ferhal", doc_string=doc
        )
        model.ir_version = IR_VERSION
        helper.set_model_props(model, props)
        onnx.checker.check_model(model)
        return model


def same_pads(size: int, kernel: int, stride: int) -> tuple[int, int]:
    """TensorFlow 'same' padding for one axis: (before, after), the odd pixel after."""
    out = -(-size // stride)
    total = max((out - 1) * stride + kernel - size, 0)
    return total // 2, total - total // 2


def out_size(size: int, kernel: int, stride: int, before: int, after: int) -> int:
    """Output length of a conv/pool along one axis."""
    return (size + before + after - kernel) // stride + 1
