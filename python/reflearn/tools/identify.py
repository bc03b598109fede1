"""`reflearn identify SCENARIO [--out DIR]`: the scenario's closed loop as a linear model.

One run on the plant with x_r = a NURBS trajectory (seed `identify.seed`, the stage's working
range) plus band-limited white noise (`identify.noise_rms` [um] up to `identify.noise_cutoff`
[Hz]); where the plant maps u_ff, a second run with u_ff = noise [V] on a slow NURBS x_r. Each
channel gives an FIR model by regularised least squares (ident.fit.fit_fir), the measured
frequency response with coherence, and a Bode plot; written to DIR (default
models/ident-NAME): `x_r.npz/.json`, `u_ff.npz/.json`, `bode.png`, `identify.json`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..ident.experiment import identify_plant
from ..results import save_figure
from ..scenario import Scenario
from ..wiring import make_plant

def identify(resolved: Scenario, out: Path, plot: bool = True) -> dict:
    """Run the identification of `resolved`'s plant; writes the models (and bode.png) to `out`."""
    plant = make_plant(resolved.plant)
    try:
        models, summary = identify_plant(plant, resolved, out)
    finally:
        plant.close()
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
    save_figure(fig, path)


def _peak(s: dict) -> str:
    """The resonance peak of a channel's summary: its height above DC, or |G| where it passes no DC."""
    if s.get("peak_hz") is None:        # a summary written before peaks were reported
        return ""
    height = s["peak_db"]
    size = f"{height:+.1f} dB above DC" if height is not None and np.isfinite(height) else \
        f"|G| {s['peak_gain']:.3g} {s['output_unit']}/{s['input_unit']}"
    return f", peak {size} at {s['peak_hz']:.0f} Hz"


def format_summary(summary: dict) -> str:
    """One line per channel: the bandwidth (the first -3 dB crossing from DC: ident.model.FirModel.bandwidth),
    the resonance peak (the largest |G|: its height above DC and frequency), delay, DC gain, fit residual."""
    lines = []
    for ch, s in summary.items():
        lines.append(f"{ch} -> x: bandwidth {s['bandwidth_hz']:.1f} Hz (-3 dB; {s['rise_bandwidth_hz']:.0f} Hz from the "
                     f"rise time){_peak(s)}, delay {s['delay_samples']} sample(s) beyond the hold "
                     f"({s['delay_s'] * 1e3:.2f} ms), "
                     f"DC gain {s['dc_gain']:.3f} {s['output_unit']}/{s['input_unit']}, fit residual "
                     f"{s['fit_rms'] * 1e3:.1f} nm rms; {s['file']}")
    return "\n".join(lines)
