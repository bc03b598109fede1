"""Norm-optimal ILC (Amann, Owens and Rogers; Norrlöf's optimisation-based ILC) in lifted form.

Each update minimises, for the next correction c_{j+1} = c_j + d (c = x_r - x_r^1 [um] or u_ff [V]),

    J(d) = |e_j + G d|^2 + s |d|^2 + r |c_j + d|^2,     e = x - x_d [um],

with G the identified FIR model over the whole trial (ident.lifted: Toeplitz, FFT products,
conjugate gradients; no N x N matrix, so 20,000-100,000 samples per trial are fine):

    (G'G + (s + r) I) d = -G' e_j - r c_j.

s weighs the change (the learning speed and the robustness to model error), r the correction
itself (a bounded, smaller correction: a converged error > 0 where the model is poor). In the
frequency domain (long trials) L = G* / (|G|^2 + s + r), Q = 1; q_cutoff adds a zero-phase Q.
"""
from __future__ import annotations

import numpy as np

from ..ident.lifted import LiftedModel
from .correction import CorrectionLearner


class NormOptimalIlcLearner(CorrectionLearner):
    def __init__(self, sample_time: float, model, target: str = "x_r", s: float = 0.05, r: float = 0.0,
                 q_cutoff: float = 1000.0, patience: int = 3, rtol: float = 1e-6):
        super().__init__(sample_time, model, target, q_cutoff, patience)
        if s + r <= 0:
            raise ValueError("s + r must be > 0")
        self.s, self.r, self.rtol = s, r, rtol
        self.lifted = None

    def step(self, e: np.ndarray) -> np.ndarray:
        """d of the normal equations above, shape (N,)."""
        if self.lifted is None or self.lifted.n != len(e):
            self.lifted = LiftedModel(self.model, len(e))
        rhs = -self.lifted.adjoint(e) - self.r * self.correction
        return self.lifted.solve(rhs, self.s + self.r, rtol=self.rtol)

    def l_response(self, freqs: np.ndarray) -> np.ndarray:
        """The long-trial equivalent L = G* / (|G|^2 + s + r) of the model G."""
        g = self.model.response(freqs)
        return np.conj(g) / (np.abs(g) ** 2 + self.s + self.r)

    def leak(self, freqs: np.ndarray) -> np.ndarray:
        """r / (|G|^2 + s + r): the r term's pull of the correction towards 0."""
        return self.r / (np.abs(self.model.response(freqs)) ** 2 + self.s + self.r)
