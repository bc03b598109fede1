"""The offline generator (Fig. 3): x_d -> x_r_off with a trained model's ONNX graph in onnxruntime."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..roles import Command
from ..signals import zero_phase_lowpass
from .features import N_BASE_FEATURES, desired_base, history_columns, lookahead_rows
from .network import ModelError

FORMAT = "reflearn-dnn/2"         # model.json's format; /2: network.npz replaces weights.pt


def read_meta(model_dir: Path) -> dict:
    path = Path(model_dir) / "model.json"
    if not path.exists():
        raise ModelError(f"{path}: not found (train the model with `reflearn train SCENARIO`)")
    try:
        meta = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as e:
        raise ModelError(f"{path}: not JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise ModelError(f"{path}: format {found!r}, expected {FORMAT!r} (retrain with `reflearn train --force`)")
    return meta


CHUNK = 16384       # rows per onnxruntime run: activations of about 4 MB a layer


class DnnGenerator:
    """x_d -> x_r_off: the model folder's model.onnx, checked by the onnx checker, in onnxruntime."""

    def __init__(self, model_dir: str | Path, band: float = 0.0):
        """band [Hz]: keep only the DNN's departure from x_d below it (a zero-phase low-pass of x_r_off - x_d;
        0: all of it). A learner that starts from x_r_off corrects only what its error filter passes: what the
        DNN adds above that band stays in the reference for good (measured on a 100 Hz sine: 115 nm of
        350-1000 Hz and 71 nm of 1-5 kHz, against 7.7 and 3.2 nm of error there from x_r = x_d)."""
        if band < 0:
            raise ValueError(f"band = {band}: expected 0 (off) or a cut-off > 0 [Hz]")
        self.band = band
        import onnx                 # deferred: heavy, and only generators need them
        import onnxruntime as ort
        self.model_dir = Path(model_dir)
        self.meta = read_meta(self.model_dir)
        onnx_path = self.model_dir / "model.onnx"
        if not onnx_path.exists():
            raise ModelError(f"{onnx_path}: not found (train it with `reflearn train SCENARIO`)")
        try:
            onnx.checker.check_model(str(onnx_path))      # a model file is data: checked before a session opens
        except Exception as e:      # onnx raises its own ValidationError and protobuf's DecodeError
            raise ModelError(f"{onnx_path}: refused by the ONNX checker: {str(e).splitlines()[0]}") from None
        try:
            self.session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
        except Exception as e:      # onnxruntime's own exceptions: a graph it cannot load
            raise ModelError(f"{onnx_path}: refused by onnxruntime: {' '.join(str(e).split())[:300]}") from None
        self.sample_time = float(self.meta["sample_time"])
        self.history = [int(v) for v in self.meta.get("history", [])]     # none before histories existed
        width = self.session.get_inputs()[0].shape[1]
        if width != N_BASE_FEATURES + len(self.history):
            raise ModelError(f"{onnx_path}: takes {width} features, its model.json's history of "
                             f"{len(self.history)} lags makes {N_BASE_FEATURES + len(self.history)}")

    def predict(self, feats: np.ndarray) -> np.ndarray:
        """The network on every row of `feats` (N, 27 + the history's lags)."""
        try:
            return self.session.run(["x_r"], {"features": np.asarray(feats, np.float64)})[0][:, 0]
        except Exception as e:      # e.g. a graph that asks for more memory than there is
            raise ModelError(f"{self.model_dir / 'model.onnx'}: failed in onnxruntime: "
                             f"{' '.join(str(e).split())[:300]}") from None

    def generate(self, t, x_d) -> Command:
        dt, x_d = float(t[1] - t[0]), np.asarray(x_d, float)
        if abs(dt - self.sample_time) > 1e-12:
            raise ModelError(f"{self.model_dir}: trained at sample time {self.sample_time} s, the plant steps {dt} s")
        # a block of rows at a time (each row is independent): features and activations of a 60 s
        # trajectory at once (600,000 rows) held 1 GB (docs/speed.md)
        base, n = desired_base(x_d, dt), len(x_d)
        x_r = np.empty(n)
        for i in range(0, n, CHUNK):
            j = min(i + CHUNK, n)
            past = history_columns(x_d[max(0, i - max(self.history, default=0)):j], self.history)[-(j - i):]
            x_r[i:j] = self.predict(np.hstack([lookahead_rows(base, i, j), past]))
        if self.band > 0:
            x_r = x_d + zero_phase_lowpass(x_r - x_d, self.band, dt)
        return Command(x_r=x_r)


class ForwardDnnGenerator(DnnGenerator):
    """Forward-DNN [27]: x_r = x_d for the PID, u_ff from the open-loop inverse model."""

    def generate(self, t, x_d) -> Command:
        return Command(x_r=np.array(x_d, float), u_ff=super().generate(t, x_d).x_r)
