"""Filtered (heuristic) ILC: c_{j+1} = Q (c_j - L e_j) with a zero-phase low-pass Q and a learning
filter L of one of two kinds (the IterativeLearningControl.jl / MATLAB ILC-block designs):

- l = "lead":    L = gain z^lead, a gain with a phase lead of `lead` samples (the P-type law of
                 learn/ilc.py, but with Q on the correction, so |Q(1 - L G)| < 1 can hold);
- l = "inverse": L = gain G* / (|G|^2 + beta), the identified model's inverse, regularised by
                 beta where |G| is small, applied non-causally through FFTs.

e = x - x_d [um]; c is x_r - x_r^1 [um] or u_ff [V] (target); the model (`model`, a file of
`reflearn identify`) must be of the target's channel.
"""
from __future__ import annotations

import numpy as np

from .correction import CorrectionLearner
from ..roles import Command, LearningStopped
from ..signals import advance, check_lead, lead_too_long


class FilteredIlcLearner(CorrectionLearner):
    def __init__(self, sample_time: float, model, target: str = "x_r", l: str = "inverse", gain: float = 0.5,
                 lead: int = 2, beta: float = 0.01, q_cutoff: float | str = "auto", patience: int = 3):
        super().__init__(sample_time, model, target, q_cutoff, patience)
        if l not in ("lead", "inverse"):
            raise ValueError("l must be 'lead' or 'inverse'")
        if beta <= 0 and l == "inverse":
            raise ValueError("beta must be > 0 (it bounds the inverse where |G| is small)")
        check_lead(lead)
        self.l, self.gain, self.lead, self.beta = l, gain, lead, beta

    def start(self, t, x_d, first: Command) -> Command:
        if self.l == "lead" and (why := lead_too_long(self.lead, len(x_d))):
            raise LearningStopped(why)
        return super().start(t, x_d, first)

    def step(self, e: np.ndarray) -> np.ndarray:
        """-L e, shape (N,)."""
        if self.l == "lead":
            return -self.gain * (np.roll(e, -self.lead) if self.back_to_back == 0 else advance(e, self.lead))
        n = len(e)
        if self.back_to_back == 0:   # circular: the change repeats in every trial after it (learn.correction)
            return -np.fft.irfft(self._inverse(self.model.on_fft_grid(n)) * np.fft.rfft(e), n)
        n_fft = int(2 ** np.ceil(np.log2(2 * n + len(self.model.taps))))
        g = self.model.on_fft_grid(n_fft)
        padded = np.concatenate([e, np.full(n_fft - n, 0.0)])
        return -np.fft.irfft(self._inverse(g) * np.fft.rfft(padded), n_fft)[:n]

    def _inverse(self, g: np.ndarray) -> np.ndarray:
        return self.gain * np.conj(g) / (np.abs(g) ** 2 + self.beta)

    def l_response(self, freqs: np.ndarray) -> np.ndarray:
        if self.l == "lead":
            return self.gain * np.exp(2j * np.pi * np.asarray(freqs) * self.lead * self.sample_time)
        return self._inverse(self.model.response(freqs))
