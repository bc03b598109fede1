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


def lowpass_response(freqs: np.ndarray, cutoff: float, sample_time: float, order: int = 2) -> np.ndarray:
    """|B(f)|^2 of signals.zero_phase_lowpass (Butterworth run forward and backward): real, >= 0."""
    if cutoff <= 0:
        return np.ones_like(freqs, dtype=float)
    from scipy import signal      # deferred: scipy.signal takes longer to import than numpy itself
    sos = signal.butter(order, cutoff, fs=1.0 / sample_time, output="sos")
    _, h = signal.sosfreqz(sos, worN=np.asarray(freqs, float), fs=1.0 / sample_time)
    return np.abs(h) ** 2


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
