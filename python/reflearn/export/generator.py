"""A trained DNN generator (a model folder) as a self-contained C FMU (fmus/DnnGenerator):
the model's network (network.npz, reflearn.dnn.network) goes into resources/weights.bin."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..fmi import build as fmubuild
from ..fmi.description import editor
from ..dnn.generator import read_meta
from ..dnn.network import ModelError, Network
from .reference import ExportError

GENERATOR = "DnnGenerator"
WEIGHTS = "weights.bin"          # the generator's network under resources/ (fmus/DnnGenerator/README.md)

WEIGHTS_MAGIC = b"RLDNNGEN"
WEIGHTS_VERSION = 2             # 2: the history's lags after the layer sizes


def weights_bytes(net: Network) -> bytes:
    """resources/weights.bin: the little-endian layout of fmus/DnnGenerator/README.md."""
    sizes = [len(net.mean)] + [len(b) for _, b in net.layers]
    head = WEIGHTS_MAGIC + np.array([WEIGHTS_VERSION, len(net.layers), len(net.history), *sizes, *net.history],
                                    "<u4").tobytes()
    head += b"\0" * (-len(head) % 8)
    parts = [[net.sample_time], net.mean, net.std, [net.y_scale]]
    for W, b in net.layers:
        parts += [np.asarray(W).reshape(-1), b]
    return head + np.concatenate([np.asarray(p, "<f8").reshape(-1) for p in parts]).tobytes()


def read_weights(data: bytes) -> Network:
    """Parse weights.bin (the inverse of weights_bytes)."""
    if data[:8] != WEIGHTS_MAGIC:
        raise ExportError("not a reflearn weights file")
    version, n_layers, n_history = np.frombuffer(data, "<u4", 3, 8)
    if version != WEIGHTS_VERSION:
        raise ExportError(f"weights format version {version}, expected {WEIGHTS_VERSION}")
    sizes = np.frombuffer(data, "<u4", int(n_layers) + 1, 20).astype(int)
    lags = np.frombuffer(data, "<u4", int(n_history), 20 + 4 * len(sizes)).astype(int)
    off = 20 + 4 * (len(sizes) + len(lags))
    v = np.frombuffer(data, "<f8", offset=off + (-off % 8)).astype(float)
    n0, i = sizes[0], 2 * sizes[0] + 2
    layers = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers.append((v[i:i + a * b].reshape(b, a), v[i + a * b:i + a * b + b]))
        i += a * b + b
    return Network(float(v[0]), v[1:1 + n0], v[1 + n0:1 + 2 * n0], float(v[1 + 2 * n0]), layers,
                   tuple(int(v) for v in lags))


def load_network(model_dir) -> Network:
    """The network of a trained inverse model (reflearn train): model.json and network.npz, as data."""
    model_dir = Path(model_dir)
    if not model_dir.is_dir():
        raise ExportError(f"{model_dir}: not a folder (a trained model folder from `reflearn train`)")
    try:
        meta = read_meta(model_dir)
        if meta.get("output", "x_r") != "x_r":
            raise ExportError(f"{model_dir / 'model.json'}: a model of {meta.get('output')!r} (a Forward-DNN); the "
                              "generator FMU outputs x_r and needs an inverse model (generator = \"dnn\")")
        return Network.load(model_dir)
    except ModelError as e:
        raise ExportError(str(e)) from None


def _generator_description(sample_time: float, fmi_version: int):
    """Ts and the DefaultExperiment's step: the network's sample time."""
    return editor(fmi_version, f"{GENERATOR} modelDescription.xml", starts={"Ts": sample_time},
                  experiment={"stepSize": sample_time}, fixed_step=sample_time)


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
