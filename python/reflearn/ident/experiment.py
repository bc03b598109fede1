"""The identification experiment on a plant: one run with x_r = a NURBS trajectory plus band-limited
noise, and (where u_ff is mapped) one with noise on u_ff; each gives an FIR model (ident.fit) and
the measured FRF with coherence, saved to a folder (`x_r.npz/.json`, `u_ff.npz/.json`,
`identify.json`). `reflearn identify` (tools/identify.py) and the run layer (a method whose
model is missing) both call `identify_plant`."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..axes import signal_unit
from ..results import atomic_write_text
from ..trajectories import NurbsSpec, random_nurbs
from .fit import fit_fir, measured_response
from .model import FirModel

def excitation(n: int, step: float, rms: float, cutoff: float, seed: int) -> np.ndarray:
    """Band-limited white noise (4th-order Butterworth up to `cutoff` [Hz]) of `rms`, shape (n,);
    zeros for rms = 0."""
    if rms <= 0:
        return np.zeros(n)
    noise = np.random.default_rng(seed).standard_normal(n)
    cutoff = min(cutoff, 0.45 / step)
    from scipy import signal      # deferred: scipy.signal takes longer to import than numpy itself
    band = signal.sosfilt(signal.butter(4, cutoff, fs=1.0 / step, output="sos"), noise)
    return rms * band / np.std(band)


def identify_channel(plant, base: dict, channel: str, probe: np.ndarray, opts,
                     known: FirModel | None = None) -> tuple[FirModel, dict]:
    """One run with `probe` added to input `channel`; FIR model and measured FRF of channel -> x
    (opts: the scenario's [identify], its n_taps and gamma).
    `known`: the model of the x_r channel, whose response to base["x_r"] is taken off x first."""
    inputs = {k: np.array(v, float) for k, v in base.items()}
    inputs[channel] = inputs.get(channel, np.zeros_like(probe)) + probe
    x = plant.simulate(inputs)["x"]
    if known is not None:
        x = x - known.predict(inputs["x_r"])
    return fit_channel(inputs[channel], x, probe, plant.step, opts, channel)


def fit_channel(u: np.ndarray, x: np.ndarray, probe: np.ndarray, step: float, opts, channel: str,
                output: str = "x") -> tuple[FirModel, dict]:
    """The FIR model and measured FRF of input `channel` (u, (N,)) -> `output` (x, (N,)) from one run
    whose excitation on that input was `probe`; step [s] the sample time."""
    taps = fit_fir(u, x, int(opts.n_taps), gamma=opts.gamma)
    frf = measured_response(u, x, step)
    model = FirModel(taps, step, input=channel, output=output, input_unit=signal_unit(channel) or "V",
                     output_unit=signal_unit(output) or "um", measured=frf)
    pred = model.predict(u) + x[0]
    model.info = {"fit_rms": float(np.sqrt(np.mean((x - pred) ** 2))), "excitation_rms": float(np.std(probe)),
                  "samples": len(u), "coherence_median_to_bw": _median_coherence(frf, model)}
    return model, frf


def _median_coherence(frf: dict, model: FirModel) -> float:
    top = model.bandwidth()
    band = (frf["freqs"] > 0) & (frf["freqs"] <= (2 * top if np.isfinite(top) else 1000.0))
    return float(np.median(frf["coherence"][band]))


def identify_plant(plant, resolved, out: Path) -> tuple[dict, dict]:
    """Identify `plant` with the [identify] options of `resolved` (a scenario.Scenario: parse fills their
    defaults) on its trajectory range; writes the models to `out`; returns ({channel: (model, frf)}, summary)."""
    opts = resolved.identify
    traj = resolved.trajectory
    t, x_nurbs = random_nurbs(NurbsSpec(seed=int(opts.seed), duration=opts.duration, sample_time=plant.step,
                                        low=traj.low, high=traj.high, max_speed=traj.max_speed))
    n = len(t)
    models = {"x_r": identify_channel(plant, {"x_r": x_nurbs}, "x_r",
                                      excitation(n, plant.step, opts.noise_rms, opts.noise_cutoff, 1), opts)}
    if "u_ff" in plant.inputs:
        probe = excitation(n, plant.step, opts.uff_noise_rms, opts.noise_cutoff, 2) + excitation(
            n, plant.step, opts.uff_low_rms, opts.uff_low_cutoff, 3)
        models["u_ff"] = identify_channel(plant, {"x_r": x_nurbs}, "u_ff", probe, opts, known=models["x_r"][0])
    out.mkdir(parents=True, exist_ok=True)
    summary = {ch: {**m.summary(), "file": str(m.save(out / ch, frf))} for ch, (m, frf) in models.items()}
    atomic_write_text(out / "identify.json", json.dumps({"options": opts.to_dict(), "channels": summary}, indent=2, default=float))
    return models, summary
