"""The trained network as one object: x_r = f[0] + y_scale * MLP((f - mean) / std), f the features of
dnn.features (27, and one per lag of its history).

Everything else is derived from it: the ONNX graph onnxruntime runs (to_onnx), the C
generator FMU's weights (reflearn.export.generator.weights_bytes), and the stored form in a
model folder, network.npz (save / load: plain arrays, read with allow_pickle=False)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..results import atomic_write_bytes, write_npz
from .features import N_BASE_FEATURES

FILE = "network.npz"
N_FEATURES = N_BASE_FEATURES
MAX_LAG = 1_000_000                 # [samples] of a history: 100 s at 10 kHz


FOLD_EPS = 1e-6     # fold_linear's carrier scale: tanh(u) = u to 3e-11 relative where the linear part is below 10


def fold_linear(layers: list, w: np.ndarray, c: float, eps: float = FOLD_EPS) -> list:
    """`layers` (an MLP, tanh between layers) with w . h0 + c added to its output, as an MLP of the same form:
    one more unit per hidden layer carries eps (w . h0 + c) through the tanh layers, where tanh is the
    identity to within (eps z)^2 / 3 (z the normalised linear output, a few units: below 1e-10 of it), and
    the last layer takes it back with weight 1 / eps. The ONNX graph and the C generator FMU run it as any
    other network."""
    if len(layers) == 1:
        W, b = layers[0]
        return [(W + w[None, :], b + c)]
    out = []
    for i, (W, b) in enumerate(layers):
        if i == 0:
            out.append((np.vstack([W, eps * w[None, :]]), np.r_[b, eps * c]))
        elif i < len(layers) - 1:
            Wn = np.zeros((W.shape[0] + 1, W.shape[1] + 1))
            Wn[:-1, :-1], Wn[-1, -1] = W, 1.0
            out.append((Wn, np.r_[b, 0.0]))
        else:
            out.append((np.hstack([W, [[1.0 / eps]]]), b.copy()))
    return out


class ModelError(RuntimeError):
    """A model folder or file that cannot be used: the message names it and says why."""


@dataclass
class Network:
    sample_time: float            # [s] the plant's sample time it was trained at
    mean: np.ndarray              # (n_features,) feature means
    std: np.ndarray               # (n_features,) feature standard deviations (> 0)
    y_scale: float                # [um] (or [V] for a Forward-DNN) scale of the residual
    layers: list                  # [(W (n_out, n_in), b (n_out,))], tanh after all but the last
    history: tuple = ()           # lags [samples] of the history features (dnn.features.history_columns)

    @property
    def n_features(self) -> int:
        return N_FEATURES + len(self.history)

    def check(self, where: str) -> "Network":
        lags = list(self.history)
        if lags != sorted(set(lags)) or any(not 1 <= lag <= MAX_LAG for lag in lags):
            raise ModelError(f"{where}: history {lags}: expected increasing lags of 1 to {MAX_LAG} samples")
        width = n = self.n_features
        for i, (W, b) in enumerate(self.layers):
            if W.ndim != 2 or W.shape[1] != width or b.shape != (W.shape[0],):
                raise ModelError(f"{where}: layer {i} has W {W.shape} and b {b.shape}, expected ({len(b)}, {width})")
            width = W.shape[0]
        if not self.layers or width != 1 or self.mean.shape != (n,) or self.std.shape != (n,):
            raise ModelError(f"{where}: expected {n} features and one output")
        values = np.concatenate([self.mean, self.std, [self.y_scale, self.sample_time]]
                                + [np.r_[W.reshape(-1), b] for W, b in self.layers])
        if not np.all(np.isfinite(values)) or np.any(self.std <= 0) or not self.sample_time > 0:
            raise ModelError(f"{where}: non-finite weights, a std <= 0 or a sample time <= 0")
        return self

    def save(self, model_dir: Path) -> Path:
        arrays = {"sample_time": np.float64(self.sample_time), "mean": self.mean, "std": self.std,
                  "y_scale": np.float64(self.y_scale), "history": np.asarray(self.history, np.float64)}
        for i, (W, b) in enumerate(self.layers):
            arrays[f"W{i}"], arrays[f"b{i}"] = W, b
        path = Path(model_dir) / FILE
        write_npz(path, {k: np.asarray(v, np.float64) for k, v in arrays.items()})
        return path

    @classmethod
    def load(cls, model_dir: str | Path) -> "Network":
        path = Path(model_dir) / FILE
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k].astype(np.float64) for k in z.files}
        except FileNotFoundError:
            raise ModelError(f"{path}: not found (is {Path(model_dir)} a model folder from `reflearn train`?)") from None
        except (ValueError, OSError) as e:       # object arrays (pickles) are refused here too
            raise ModelError(f"{path}: not a plain-array network file ({e})") from None
        try:
            n = sum(1 for k in arrays if k.startswith("W"))
            layers = [(arrays[f"W{i}"], arrays[f"b{i}"].reshape(-1)) for i in range(n)]
            lags = arrays.get("history", np.zeros(0)).reshape(-1)     # none in a model from before histories
            if not np.all((lags == np.round(lags)) & (np.abs(lags) <= MAX_LAG)):
                raise ModelError(f"{path}: history {lags.tolist()}: expected whole numbers of samples")
            net = cls(float(arrays["sample_time"]), arrays["mean"].reshape(-1), arrays["std"].reshape(-1),
                      float(arrays["y_scale"]), layers, tuple(int(v) for v in lags))
        except KeyError as e:
            raise ModelError(f"{path}: missing array {e}") from None
        return net.check(str(path))

    def to_onnx(self, path: Path) -> None:
        """The network as one ONNX graph in float64, normalisation and skip connection inside.

        Double precision throughout (weights trained in float32 are stored exactly), so that
        the C generator computing in double (fmus/DnnGenerator) agrees with onnxruntime."""
        import onnx       # deferred: only training writes ONNX
        from onnx import TensorProto, helper, numpy_helper
        f64 = lambda a: np.asarray(a, dtype=np.float64)  # noqa: E731
        inits = [numpy_helper.from_array(f64(self.mean)[None], "mean"),
                 numpy_helper.from_array(f64(self.std)[None], "std"),
                 numpy_helper.from_array(f64([self.y_scale]), "y_scale"),
                 numpy_helper.from_array(np.array([0], np.int64), "start0"),
                 numpy_helper.from_array(np.array([1], np.int64), "end1"),
                 numpy_helper.from_array(np.array([1], np.int64), "axis1")]
        nodes = [helper.make_node("Sub", ["features", "mean"], ["centred"]),
                 helper.make_node("Div", ["centred", "std"], ["h0"])]
        last = len(self.layers) - 1
        for i, (W, b) in enumerate(self.layers):
            inits += [numpy_helper.from_array(f64(W), f"W{i}"), numpy_helper.from_array(f64(b), f"b{i}")]
            out = f"z{i}" if i < last else "residual_n"
            nodes.append(helper.make_node("Gemm", [f"h{i}", f"W{i}", f"b{i}"], [out], transB=1))
            if i < last:
                nodes.append(helper.make_node("Tanh", [out], [f"h{i + 1}"]))
        nodes += [helper.make_node("Mul", ["residual_n", "y_scale"], ["residual"]),
                  helper.make_node("Slice", ["features", "start0", "end1", "axis1"], ["x_now"]),
                  helper.make_node("Add", ["x_now", "residual"], ["x_r"])]
        graph = helper.make_graph(nodes, "reflearn_dnn_generator",
                                  [helper.make_tensor_value_info("features", TensorProto.DOUBLE, ["N", self.n_features])],
                                  [helper.make_tensor_value_info("x_r", TensorProto.DOUBLE, ["N", 1])], inits)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="reflearn")
        model.ir_version = 8
        onnx.checker.check_model(model)
        atomic_write_bytes(Path(path), model.SerializeToString())
