"""Predicted convergence of a linear learning law: |Q (1 - L G)| over frequency, and its margin to 1.

For a correction c (x_r - x_r^1, or u_ff) learnt as c_{j+1} = Q (c_j - L e_j), e = x - x_d, on a
loop e_j = G c_j + e_0, the correction converges monotonically in the frequency domain where
|Q(e^{jw}) (1 - L(e^{jw}) G(e^{jw}))| < 1. With Q on the update only (c_{j+1} = c_j - Q L e_j,
the P-type learner of learn/ilc.py) the factor is |1 - Q L G|. G is a model (an identified one
predicts; one identified on another stage checks robustness).

The learners' laws: the model-based ILCs' (learn/correction.py and its subclasses), the P-type ILC's
(L = gain z^lead, Q on the update) and the RBFNN's (learn/rbfnn.py: with fixed Z_k a PD-type law,
L = gain |B_cutoff|^2 (1 + j sin(w Ts) / (alpha Ts)), Q on the correction). `predict` is what the
registry's prediction hooks (registry.LearnerEntry.predict) call.
"""
from __future__ import annotations

import numpy as np

from ..axes import single_axis_name
from ..ident.model import FirModel
from ..signals import lowpass_response    # the learners call it here, beside their other convergence figures


def frequency_grid(sample_time: float, points: int = 2000) -> np.ndarray:
    """[Hz] from 1 Hz to just below Nyquist, log-spaced, shape (points,)."""
    return np.logspace(0, np.log10(0.499 / sample_time), points)


def factor(plant: FirModel, l_response, q: np.ndarray, freqs: np.ndarray, q_on: str = "correction",
           leak: np.ndarray | float = 0.0) -> np.ndarray:
    """|Q (1 - L G - leak)| (q_on = "correction") or |1 - Q L G| (q_on = "update") at freqs [Hz], shape
    (F,); l_response: freqs -> L(e^{jw}) (complex, shape (F,)); leak: a law that also shrinks the
    correction by leak * c each iteration (norm-optimal ILC's r term).

    A multi-axis plant (ident.coupled: response (F, k, k)) with L and leak (F, k, k): the spectral radius
    of Q (I - L G - leak) (or I - Q L G) at each frequency, shape (F,)."""
    g = plant.response(freqs)
    if g.ndim == 1:
        lg = l_response(freqs) * g + leak
        return np.abs(q * (1 - lg)) if q_on == "correction" else np.abs(1 - q * lg)
    eye = np.eye(g.shape[-1])
    lg = l_response(freqs) @ g + np.asarray(leak) * (eye if np.ndim(leak) == 0 else 1)
    qm = np.asarray(q, float)[:, None, None]
    m = qm * (eye - lg) if q_on == "correction" else eye - qm * lg
    return np.max(np.abs(np.linalg.eigvals(m)), axis=-1)


AUTO = "auto"              # q_cutoff = "auto": robust_cutoff chooses it from the identified model
AUTO_MARGIN = 0.1          # the margin robust_cutoff keeps: the bound of |Q (1 - L G)| at most 0.9
SHIFT = 0.03               # the loop's dynamics may move by 3 % in frequency between identification and use


def model_error(model: FirModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(freqs [Hz], G of the model there, its error bound [output unit / input unit]), each (F,), on the
    measured FRF's grid (above 0 Hz): |G_measured - G_model| plus two standard deviations of the H1
    estimate, |G_measured| sqrt((1 - coh) / (2 n coh)) for coherence coh and n averages (Bendat and Piersol),
    large where the identification did not excite the loop; plus what a shift of the dynamics by SHIFT in
    frequency changes in G (a piezo's hysteresis moves a lightly damped peak with the stroke: there this term
    dominates). A model without its measured FRF (made in code, not by `reflearn identify`) gets the shift term
    alone, on a 1 Hz .. Nyquist grid."""
    m = model.measured
    if not m:
        f = frequency_grid(model.sample_time)
        g = model.response(f)
        return f, g, _shift_error(model, f, g)
    keep = np.asarray(m["freqs"]) > 0
    f, measured, coh = np.asarray(m["freqs"])[keep], np.asarray(m["response"])[keep], np.asarray(m["coherence"])[keep]
    coh = np.clip(coh, 1e-9, 1.0)
    sigma = np.abs(measured) * np.sqrt((1 - coh) / (2 * int(m.get("averages", 1)) * coh))
    g = model.response(f)
    return f, g, np.abs(measured - g) + 2 * sigma + _shift_error(model, f, g)


def _shift_error(model: FirModel, f: np.ndarray, g: np.ndarray) -> np.ndarray:
    return np.maximum(np.abs(model.response(f * (1 + SHIFT)) - g), np.abs(model.response(f * (1 - SHIFT)) - g))


def robust_cutoff(model: FirModel, l_response, leak=None, margin: float = AUTO_MARGIN) -> dict:
    """The highest cutoff [Hz] of the zero-phase Q on the correction (c_{j+1} = Q (c_j - L e_j)) that keeps the
    robust bound |Q| (|1 - L G - leak| + |L| dG) at or below 1 - margin at every frequency where the law alone
    reaches 1 (G the model, dG its error bound on the measured FRF's grid: model_error). Below that the law
    converges on any loop within the identification's error without Q (slowly where its bound nears 1), so Q
    is kept open there; above it Q cuts the learning off before the model can no longer be trusted.
    Candidates from 20 Hz to 0.45 / Ts, log-spaced (100). l_response, leak: freqs -> L(e^{jw}), the leak
    (callables; leak None: 0).

    Returns {q_cutoff_hz (0: no Q needed), margin, bound (the largest |Q| (...) where the law reaches 1, 0 where
    it never does), at_hz}; ValueError when even 20 Hz does not keep the margin."""
    ts = model.sample_time
    f, g, dg = model_error(model)
    ell = l_response(f)
    base = np.abs(1 - ell * g - (0.0 if leak is None else leak(f))) + np.abs(ell) * dg
    risky = base >= 1.0
    if not np.any(risky):
        return {"q_cutoff_hz": 0.0, "margin": margin, "bound": 0.0, "at_hz": float("nan")}
    chosen = None
    for cutoff in np.logspace(np.log10(20.0), np.log10(0.45 / ts), 100):
        bound = lowpass_response(f[risky], cutoff, ts) * base[risky]
        if np.max(bound) <= 1 - margin:
            i = int(np.argmax(bound))
            chosen = {"q_cutoff_hz": float(cutoff), "margin": margin, "bound": float(bound[i]),
                      "at_hz": float(f[risky][i])}
    if chosen is None:      # what even the lowest cutoff leaves: where the law itself does not converge
        bound = lowpass_response(f, 20.0, ts) * np.where(risky, base, 0)
        i = int(np.argmax(bound))
        raise ValueError(f"q_cutoff = 'auto': no Q from 20 Hz up keeps the robust bound of |Q (1 - L G)| at or below "
                         f"{1 - margin:g}; the law reaches {base[i]:.3g} at {f[i]:.0f} Hz, where Q passes it: lower "
                         f"the learning gain, or set q_cutoff [Hz] by hand")
    return chosen


def error_band(e: np.ndarray, sample_time: float, model: FirModel | None = None, above_floor: float = 10.0,
               below: float = 0.0) -> float:
    """The band [Hz] of a measured error e (N,) that learning has to reach: the highest frequency where its
    Welch spectrum (1024-sample segments) rises `above_floor` times over what sensor noise puts there, 0 for
    an error at that level. The noise: white at the median of the spectrum over the top fifth of the band
    (nothing a stage tracks is there), and, with the loop's `model` G (x_r -> x), shaped by the loop's
    sensitivity |1 - G|^2: the servo feeds the noise back, and a lightly damped peak turns it into motion
    that differs every trial, which a learner of the repeated error only doubles. What the first trial's
    error holds beyond x_d's own band (a stage's hysteresis puts harmonics there) counts; with `below` > 0
    [Hz], only below that: what lies above a learner's robust Q it cannot learn, and must not pull its Q up
    (on the Ki = 3000 stage a 1.8 kHz oscillation, 60-80 nm and thousands of times what noise puts there,
    set the band at 1855 Hz and Q at the robust 1426 Hz, where learning pumped it from 60 to 84 nm)."""
    from scipy import signal      # deferred: scipy.signal takes longer to import than numpy itself
    f, p = signal.welch(np.asarray(e, float), 1.0 / sample_time, nperseg=min(1024, len(e)))
    top = f >= 0.8 * f[-1]
    shape = np.ones_like(f) if model is None else np.abs(1 - model.response(f)) ** 2
    floor = np.median(p[top] / shape[top]) * shape
    above = f[(p > above_floor * floor) & (f > 0) & ((f < below) if below > 0 else True)]
    return float(above.max()) if len(above) else 0.0


def summary(freqs: np.ndarray, mag: np.ndarray, points: int = 200) -> dict:
    """For metrics.json: max |.|, where [Hz], margin 1 - max, whether it predicts convergence, and the
    curve at `points` of the frequencies (freqs_hz, factor) for the report's plot."""
    i = int(np.argmax(mag))
    keep = np.unique(np.linspace(0, len(freqs) - 1, points).astype(int))
    return {"max_factor": float(mag[i]), "at_hz": float(freqs[i]), "margin": float(1 - mag[i]),
            "predicted": "converges" if mag[i] < 1 else "diverges",
            "freqs_hz": freqs[keep].tolist(), "factor": mag[keep].tolist()}


def p_type_factor(options: dict, model: FirModel, sample_time: float) -> dict:
    """summary() of |1 - Q L G| for learn/ilc.py's P-type law, L = gain z^lead, Q its zero-phase
    low-pass on the update (options: gain, lead, q_cutoff, as ilc_reference's learner_options)."""
    gain, lead = options.get("gain", 0.8), options.get("lead", 2)
    f = frequency_grid(sample_time)
    q = lowpass_response(f, options.get("q_cutoff", 0.0), sample_time)
    law = lambda fr: gain * np.exp(2j * np.pi * fr * lead * sample_time)     # noqa: E731
    return summary(f, factor(model, law, q, f, q_on="update"))


def law_summary(plant: FirModel, l_response, q_cutoff: float, q_on: str, channel: str) -> dict:
    """summary() of a single-axis law's factor on `plant` (a model of the law's channel, `channel` -> x):
    |Q (1 - L G)| (q_on = "correction") or |1 - Q L G| ("update"), Q the zero-phase low-pass at q_cutoff [Hz]
    (0: none) of reflearn.signals."""
    if single_axis_name(plant.input) != channel:
        raise ValueError(f"the model is of the channel {plant.input} -> x, the learner's is {channel} -> x")
    f = frequency_grid(plant.sample_time)
    q = lowpass_response(f, q_cutoff, plant.sample_time)
    return summary(f, factor(plant, l_response, q, f, q_on=q_on))


def predict(cls, models: dict, options: dict, channel: str) -> dict:
    """A learner class's prediction from identified models (registry.LearnerEntry.predict): the learner made
    with `options` (its `model` the identified one of `channel`) and its convergence on that model.
    models: {channel: FirModel}, the channels identified ("x_r", and "u_ff" where the stage has the input)."""
    if channel not in models:
        raise ValueError(f"the prediction needs the identified {channel} -> x model "
                         f"(identified: {', '.join(models) or 'none'})")
    g = models[channel]
    return cls(sample_time=g.sample_time, **{**options, "model": g}).convergence(g)
