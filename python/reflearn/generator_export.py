"""A trained DNN generator (a model folder) as a self-contained C FMU (fmus/DnnGenerator):
the network's weights, read from model.onnx as data, go into resources/weights.bin."""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import fmubuild
from .export import ExportError, read_json

GENERATOR = "DnnGenerator"
WEIGHTS = "weights.bin"          # the generator's network under resources/ (fmus/DnnGenerator/README.md)

WEIGHTS_MAGIC = b"RLDNNGEN"
WEIGHTS_VERSION = 1



@dataclass
class Network:
    """The generator's network as data: x_r = f[0] + y_scale * MLP((f - mean) / std)."""
    sample_time: float            # [s]
    mean: np.ndarray              # (27,)
    std: np.ndarray               # (27,)
    y_scale: float                # [um]
    layers: list                  # [(W (n_out, n_in), b (n_out,))], tanh after all but the last


def weights_bytes(net: Network) -> bytes:
    """resources/weights.bin: the little-endian layout of fmus/DnnGenerator/README.md."""
    sizes = [len(net.mean)] + [len(b) for _, b in net.layers]
    head = WEIGHTS_MAGIC + np.array([WEIGHTS_VERSION, len(net.layers), *sizes], "<u4").tobytes()
    head += b"\0" * (-len(head) % 8)
    parts = [[net.sample_time], net.mean, net.std, [net.y_scale]]
    for W, b in net.layers:
        parts += [np.asarray(W).reshape(-1), b]
    return head + np.concatenate([np.asarray(p, "<f8").reshape(-1) for p in parts]).tobytes()


def read_weights(data: bytes) -> Network:
    """Parse weights.bin (the inverse of weights_bytes)."""
    if data[:8] != WEIGHTS_MAGIC:
        raise ExportError("not a reflearn weights file")
    version, n_layers = np.frombuffer(data, "<u4", 2, 8)
    if version != WEIGHTS_VERSION:
        raise ExportError(f"weights format version {version}, expected {WEIGHTS_VERSION}")
    sizes = np.frombuffer(data, "<u4", int(n_layers) + 1, 16).astype(int)
    off = 16 + 4 * (int(n_layers) + 1)
    v = np.frombuffer(data, "<f8", offset=off + (-off % 8)).astype(float)
    n0, i = sizes[0], 2 * sizes[0] + 2
    layers = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers.append((v[i:i + a * b].reshape(b, a), v[i + a * b:i + a * b + b]))
        i += a * b + b
    return Network(float(v[0]), v[1:1 + n0], v[1 + n0:1 + 2 * n0], float(v[1 + 2 * n0]), layers)


def load_network(model_dir) -> Network:
    """The network of a trained inverse model (reflearn train), read as data: model.json, and
    the initialisers of model.onnx (mean, std, y_scale, W0, b0, ...), whose graph must be the
    one reflearn.dnn.export_onnx writes (Sub, Div, (Gemm, Tanh) ..., Gemm, Mul, Slice, Add)."""
    import onnx
    from onnx import numpy_helper
    from .dnn import FORMAT, LOOKAHEAD
    model_dir = Path(model_dir)
    if not model_dir.is_dir():
        raise ExportError(f"{model_dir}: not a folder (a trained model folder from `reflearn train`)")
    meta_path, onnx_path = model_dir / "model.json", model_dir / "model.onnx"
    for p in (meta_path, onnx_path):
        if not p.exists():
            raise ExportError(f"{p}: not found (is {model_dir} a trained model folder? `reflearn train SCENARIO`)")
    meta = read_json(meta_path)
    if meta.get("format") != FORMAT:
        raise ExportError(f"{meta_path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    if meta.get("output", "x_r") != "x_r":
        raise ExportError(f"{meta_path}: a model of {meta.get('output')!r} (a Forward-DNN); the generator FMU "
                          "outputs x_r and needs an inverse model (generator = \"dnn\")")
    try:
        sample_time = float(meta["sample_time"])
        model = onnx.load(str(onnx_path), load_external_data=False)
    except (KeyError, TypeError, ValueError) as e:
        raise ExportError(f"{meta_path}: no usable sample_time ({e})") from None
    except Exception as e:          # onnx raises DecodeError and others for a file that is not a model
        raise ExportError(f"{onnx_path}: cannot be read as an ONNX model: {e}") from None
    inits = {t.name: numpy_helper.to_array(t).astype(float) for t in model.graph.initializer}
    n_layers = sum(1 for name in inits if re.fullmatch(r"W\d+", name))
    ops = [n.op_type for n in model.graph.node]
    expected = ["Sub", "Div"] + ["Gemm", "Tanh"] * (n_layers - 1) + ["Gemm", "Mul", "Slice", "Add"]
    missing = [n for n in ["mean", "std", "y_scale"] + [f"{c}{i}" for i in range(n_layers) for c in "Wb"] if n not in inits]
    if n_layers < 1 or missing or ops != expected:
        raise ExportError(f"{onnx_path}: not the graph reflearn writes (operators {', '.join(ops)}; "
                          f"missing initialisers: {', '.join(missing) or 'none'})")
    n_features = 3 * (LOOKAHEAD + 1)
    mean, std, y_scale = inits["mean"].reshape(-1), inits["std"].reshape(-1), inits["y_scale"].reshape(-1)
    layers, width = [], n_features
    for i in range(n_layers):
        W, b = inits[f"W{i}"], inits[f"b{i}"].reshape(-1)
        if W.ndim != 2 or W.shape[1] != width or W.shape[0] != len(b):
            raise ExportError(f"{onnx_path}: W{i} has shape {W.shape} and b{i} {b.shape}, expected ({len(b)}, {width})")
        layers.append((W, b))
        width = len(b)
    if mean.shape != (n_features,) or std.shape != (n_features,) or y_scale.shape != (1,) or width != 1:
        raise ExportError(f"{onnx_path}: expected {n_features} features and one output")
    values = np.concatenate([mean, std, y_scale] + [np.r_[W.reshape(-1), b] for W, b in layers])
    if not np.all(np.isfinite(values)) or np.any(std <= 0) or not sample_time > 0:
        raise ExportError(f"{onnx_path}: non-finite weights, a std <= 0 or a sample time <= 0")
    return Network(sample_time, mean, std, float(y_scale[0]), layers)


def _generator_description(sample_time: float, fmi_version: int):
    def edit(xml: str) -> str:
        xml = re.sub(r'(<DefaultExperiment [^>]*stepSize=")[^"]*"', rf'\g<1>{sample_time!r}"', xml)
        xml = re.sub(r'(name="Ts"[^\n]*? start=")[^"]*"', rf'\g<1>{sample_time!r}"', xml)
        if fmi_version == 3:
            xml = re.sub(r'fixedInternalStepSize="[^"]*"', f'fixedInternalStepSize="{sample_time!r}"', xml)
        return xml
    return edit


def export_generator(model_dir, out=None, fmi_version: int = 2) -> Path:
    """The trained DNN generator in MODEL_DIR as a self-contained C FMU (FMI 2.0 or 3.0
    co-simulation, fmus/DnnGenerator): the built template with resources/weights.bin made
    from model.onnx's initialisers (as data), Ts and the DefaultExperiment step set to the
    model's sample time. Default out: MODEL_DIR/generator_c_fmi<V>.fmu. Returns the FMU."""
    if fmi_version not in (2, 3):
        raise ExportError(f"FMI version {fmi_version!r}: expected 2 or 3")
    net = load_network(model_dir)
    out = Path(out) if out else Path(model_dir) / f"generator_c_fmi{fmi_version}.fmu"
    fmubuild.build_all(log=lambda *_: None)
    template = fmubuild.fmu_path(GENERATOR, fmi_version)
    return fmubuild.repack(template, out, {WEIGHTS: weights_bytes(net)},
                           _generator_description(net.sample_time, fmi_version))


# ---- the composed system: player -> plant ----
