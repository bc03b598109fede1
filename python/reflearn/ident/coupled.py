"""The identified k x k closed loop of a multi-axis stage (the XY stage: k = 2): one FIR model per
channel, G[i][j] from input axis j's reference (x_r, y_r) to output axis i's position (x, y) [um/um].

The diagonal channels are each axis's own loop (DC gain 1 with an integrating servo); the cross
channels are the coupling as the closed loops pass it on. A static cross coupling (a stiffness) is
rejected by the other axis's integrator, so a cross channel's DC gain is near 0 and its gain peaks
around the servos' bandwidth, where the other loop rejects least.

Saved as one folder: `coupled.json` (the axes, each channel's file and summary, the options) and one
FirModel file pair per channel (`x_r_to_x.npz/.json`, `y_r_to_x.npz/.json`, ...; ident.model), which
every tool reading a single-axis model reads too. `identify_coupled` runs the experiment: one run per
input axis (ident.experiment's NURBS plus band-limited noise on that axis's reference, the others at
rest), every output fitted from that input (ident.fit).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..axes import Axes
from ..results import atomic_write_text
from ..trajectories import NurbsSpec, random_nurbs
from .experiment import excitation, fit_channel
from .lifted import LiftedCoupled
from .model import FirModel, load_model

FILE = "coupled.json"


def channel_name(model: FirModel) -> str:
    """The file name of a channel: x_r_to_y for x_r -> y."""
    return f"{model.input}_to_{model.output}"


@dataclass
class CoupledModel:
    axes: tuple                 # axis names, e.g. ("x", "y")
    channels: list              # channels[i][j]: FirModel of input axis j's reference -> output axis i

    def __post_init__(self):
        self.axes = tuple(self.axes)
        k = len(self.axes)
        if len(self.channels) != k or any(len(row) != k for row in self.channels):
            raise ValueError(f"{k} axes need {k} x {k} channels")
        steps = {m.sample_time for row in self.channels for m in row}
        if len(steps) != 1:
            raise ValueError(f"the channels have different sample times: {sorted(steps)}")

    @property
    def k(self) -> int:
        return len(self.axes)

    @property
    def sample_time(self) -> float:
        return self.channels[0][0].sample_time

    def diagonal(self) -> list[FirModel]:
        """Each axis's own channel (what a per-axis learner uses)."""
        return [self.channels[i][i] for i in range(self.k)]

    def response(self, freqs: np.ndarray) -> np.ndarray:
        """G(e^{j w Ts}) at freqs [Hz]: (F, k, k) complex, [f, i, j] the channel j -> i."""
        return np.stack([np.stack([m.response(freqs) for m in row], axis=-1) for row in self.channels], axis=-2)

    def predict(self, u: np.ndarray) -> np.ndarray:
        """The model's outputs for references u (N, k) from rest at u[0]: (N, k)."""
        u = np.asarray(u, float)
        return np.column_stack([sum(m.predict(u[:, j]) for j, m in enumerate(row)) for row in self.channels])

    def lifted(self, n: int) -> LiftedCoupled:
        """The block Toeplitz operator over n samples (ident.lifted)."""
        return LiftedCoupled(self.channels, n)

    def summary(self) -> dict:
        """Per channel (x_r_to_y, ...): DC gain, peak gain and its frequency [Hz] (on a 0.15 Hz grid to
        Nyquist), the fit's rms residual [um]."""
        n_fft = 2 ** 16
        freqs = np.fft.rfftfreq(n_fft, self.sample_time)
        out = {}
        for row in self.channels:
            for m in row:
                mag = np.abs(m.on_fft_grid(n_fft))
                i = int(np.argmax(mag))
                out[channel_name(m)] = {"input": m.input, "output": m.output, "dc_gain": m.dc_gain,
                                        "peak_gain": float(mag[i]), "peak_hz": float(freqs[i]),
                                        "fit_rms": m.info.get("fit_rms")}
        return {"axes": list(self.axes), "sample_time": self.sample_time, "channels": out}

    def save(self, folder: str | Path, frfs: dict | None = None, options: dict | None = None) -> Path:
        """Write the channels (with their measured FRFs, frfs: channel name -> frf) and coupled.json to
        `folder`; returns coupled.json's path."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        files = [[m.save(folder / channel_name(m), (frfs or {}).get(channel_name(m))).stem for m in row]
                 for row in self.channels]
        meta = {**self.summary(), "files": files, "options": options or {}}
        atomic_write_text(folder / FILE, json.dumps(meta, indent=2, default=float) + "\n")
        return folder / FILE

    @classmethod
    def load(cls, path: str | Path) -> "CoupledModel":
        """A model saved by save (its folder or its coupled.json)."""
        path = Path(path)
        folder = path.parent if path.name == FILE else path
        meta = json.loads((folder / FILE).read_text())
        return cls(tuple(meta["axes"]), [[load_model(folder / name) for name in row] for row in meta["files"]])


def _per_axis(value, k: int) -> list[float]:
    """A scalar for every axis, or one value per axis."""
    values = np.broadcast_to(np.asarray(value, float), (k,))
    return [float(v) for v in values]


def identify_coupled(plant, axes: Axes, opts, low, high, max_speed, out: str | Path | None = None) -> CoupledModel:
    """Identify the k x k closed loop of `plant` (its inputs and outputs named by `axes`, e.g.
    reflearn.axes.XY): for each input axis j one run of opts.duration with that axis's reference a
    random NURBS over [low, high] (opts.seed, max_speed [um/s]) plus excitation noise (opts.noise_rms
    [um] up to opts.noise_cutoff [Hz]), the other references at rest at their `low`; every output i is
    fitted from reference j (opts.n_taps, opts.gamma). low, high, max_speed: one value or one per axis.
    opts: a scenario.IdentifySpec (or anything with those attributes). Written to `out` if given."""
    signals = axes.signals
    k = len(signals)
    low, high, speed = _per_axis(low, k), _per_axis(high, k), _per_axis(max_speed, k)
    channels = [[None] * k for _ in range(k)]
    frfs = {}
    for j, sj in enumerate(signals):
        t, nurbs = random_nurbs(NurbsSpec(seed=int(opts.seed), duration=opts.duration, sample_time=plant.step,
                                          low=low[j], high=high[j], max_speed=speed[j]))
        n = len(t)
        probe = excitation(n, plant.step, opts.noise_rms, opts.noise_cutoff, 1 + j)
        inputs = {s.reference: np.full(n, low[i]) for i, s in enumerate(signals)}
        inputs[sj.reference] = nurbs + probe
        measured = plant.simulate(inputs)
        for i, si in enumerate(signals):
            model, frf = fit_channel(inputs[sj.reference], measured[si.measured], probe, plant.step, opts,
                                     sj.reference, si.measured)
            channels[i][j] = model
            frfs[channel_name(model)] = frf
    coupled = CoupledModel(axes.names, channels)
    if out is not None:
        to_dict = getattr(opts, "to_dict", None)
        coupled.save(out, frfs, to_dict() if to_dict else dict(vars(opts)))
    return coupled
