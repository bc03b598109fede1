"""`reflearn identify SCENARIO [--out DIR]`: the scenario's closed loop as a linear model.

One run on the plant with x_r = a NURBS trajectory (seed `identify.seed`, the stage's working
range) plus band-limited white noise (`identify.noise_rms` [um] up to `identify.noise_cutoff`
[Hz]); where the plant maps u_ff, a second run with u_ff = noise [V] on a slow NURBS x_r. Each
channel gives an FIR model by regularised least squares (ident.fit.fit_fir), the measured
frequency response with coherence, and a Bode plot; written to DIR (default
models/ident-NAME): `x_r.npz/.json`, `u_ff.npz/.json`, `bode.png`, `identify.json`.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy import signal

from ..ident.fit import fit_fir, measured_response
from ..ident.model import FirModel
from ..scenario import SCHEMA
from ..trajectories import NurbsSpec, random_nurbs
from ..wiring import make_plant

DEFAULTS = {key: f.default for key, f in SCHEMA["identify"].items()}


def excitation(n: int, step: float, rms: float, cutoff: float, seed: int) -> np.ndarray:
    """Band-limited white noise (4th-order Butterworth up to `cutoff` [Hz]) of `rms`, shape (n,)."""
    noise = np.random.default_rng(seed).standard_normal(n)
    cutoff = min(cutoff, 0.45 / step)
    band = signal.sosfilt(signal.butter(4, cutoff, fs=1.0 / step, output="sos"), noise)
    return rms * band / np.std(band)


def identify_channel(plant, base: dict, channel: str, probe: np.ndarray, opts: dict,
                     known: FirModel | None = None) -> tuple[FirModel, dict]:
    """One run with `probe` added to input `channel`; FIR model and measured FRF of channel -> x.
    `known`: the model of the x_r channel, whose response to base["x_r"] is taken off x first."""
    inputs = {k: np.array(v, float) for k, v in base.items()}
    inputs[channel] = inputs.get(channel, np.zeros_like(probe)) + probe
    x = plant.simulate(inputs)["x"]
    if known is not None:
        x = x - known.predict(inputs["x_r"])
    u = inputs[channel]
    taps = fit_fir(u, x, int(opts["n_taps"]), gamma=opts["gamma"])
    frf = measured_response(u, x, plant.step)
    model = FirModel(taps, plant.step, input=channel, input_unit="um" if channel == "x_r" else "V")
    pred = model.predict(u) + x[0]
    model.info = {"fit_rms": float(np.sqrt(np.mean((x - pred) ** 2))), "excitation_rms": float(np.std(probe)),
                  "samples": len(u), "coherence_median_to_bw": _median_coherence(frf, model)}
    return model, frf


def _median_coherence(frf: dict, model: FirModel) -> float:
    top = model.bandwidth()
    band = (frf["freqs"] > 0) & (frf["freqs"] <= (2 * top if np.isfinite(top) else 1000.0))
    return float(np.median(frf["coherence"][band]))


def identify(resolved: dict, out: Path, plot: bool = True) -> dict:
    """Run the identification of `resolved`'s plant; writes the models to `out`; returns the summary."""
    opts = {**DEFAULTS, **resolved.get("identify", {})}
    plant = make_plant(resolved["plant"])
    traj = resolved["trajectory"]
    t, x_nurbs = random_nurbs(NurbsSpec(seed=int(opts["seed"]), duration=opts["duration"], sample_time=plant.step,
                                        low=traj["low"], high=traj["high"], max_speed=traj["max_speed"]))
    n = len(t)
    models = {"x_r": identify_channel(plant, {"x_r": x_nurbs}, "x_r",
                                      excitation(n, plant.step, opts["noise_rms"], opts["noise_cutoff"], 1), opts)}
    if "u_ff" in plant.inputs:
        models["u_ff"] = identify_channel(plant, {"x_r": x_nurbs}, "u_ff",
                                          excitation(n, plant.step, opts["uff_noise_rms"], opts["noise_cutoff"], 2),
                                          opts, known=models["x_r"][0])
    plant.close()
    out.mkdir(parents=True, exist_ok=True)
    summary = {ch: {**m.summary(), "file": str(m.save(out / ch, frf))} for ch, (m, frf) in models.items()}
    (out / "identify.json").write_text(json.dumps({"options": opts, "channels": summary}, indent=2, default=float))
    if plot:
        bode_plot(models, out / "bode.png")
    return summary


def bode_plot(models: dict, path: Path) -> None:
    """Bode magnitude and phase of each channel's FIR with the measured FRF, and the coherence."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    for ch, (m, frf) in models.items():
        f = frf["freqs"][1:]
        g = m.response(f)
        ax[0].semilogx(f, 20 * np.log10(np.abs(frf["response"][1:])), ".", ms=2, label=f"{ch} -> x measured")
        ax[0].semilogx(f, 20 * np.log10(np.abs(g)), label=f"{ch} -> x FIR fit")
        ax[1].semilogx(f, np.degrees(np.unwrap(np.angle(frf["response"][1:]))), ".", ms=2)
        ax[1].semilogx(f, np.degrees(np.unwrap(np.angle(g))))
        ax[2].semilogx(f, frf["coherence"][1:], label=ch)
    ax[0].set_ylabel("|G| [dB]")
    ax[1].set_ylabel("phase [deg]")
    ax[2].set_ylabel("coherence")
    ax[2].set_xlabel("frequency [Hz]")
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def format_summary(summary: dict) -> str:
    lines = []
    for ch, s in summary.items():
        lines.append(f"{ch} -> x: bandwidth {s['bandwidth_hz']:.1f} Hz (-3 dB; {s['rise_bandwidth_hz']:.0f} Hz from the "
                     f"rise time), delay {s['delay_samples']} sample(s) beyond the hold ({s['delay_s'] * 1e3:.2f} ms), "
                     f"DC gain {s['dc_gain']:.3f} {s['output_unit']}/{s['input_unit']}, fit residual "
                     f"{s['fit_rms'] * 1e3:.1f} nm rms; {s['file']}")
    return "\n".join(lines)
