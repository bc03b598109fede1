"""Norm-optimal ILC (Amann, Owens and Rogers; Norrlöf's optimisation-based ILC) in lifted form.

Each update minimises, for the next correction c_{j+1} = c_j + d (c = x_r - x_r^1 [um] or u_ff [V]),

    J(d) = |e_j + G d|^2 + s |d|^2 + r |c_j + d|^2,     e = x - x_d [um],

with G the identified FIR model over the whole trial (ident.lifted: Toeplitz, FFT products,
conjugate gradients; no N x N matrix, so 20,000-100,000 samples per trial are fine):

    (G'G + (s + r) I) d = -G' e_j - r c_j.

s weighs the change (the learning speed and the robustness to model error), r the correction
itself (a bounded, smaller correction: a converged error > 0 where the model is poor). In the
frequency domain (long trials) L = G* / (|G|^2 + s + r), Q = 1; q_cutoff adds a zero-phase Q ("auto": chosen
from the identified loop, learn.convergence.robust_cutoff).
"""
from __future__ import annotations

import numpy as np

from ..ident.lifted import LiftedModel
from ..roles import LearningStopped
from .correction import CorrectionLearner


class NormOptimalIlcLearner(CorrectionLearner):
    def __init__(self, sample_time: float, model, target: str = "x_r", s: float = 0.005, r: float = 0.0,
                 q_cutoff: float | str = "auto", patience: int = 3, rtol: float = 1e-6):
        super().__init__(sample_time, model, target, q_cutoff, patience)
        if s + r <= 0:
            raise ValueError("s + r must be > 0")
        self.s, self.r, self.rtol = s, r, rtol
        self.lifted = None

    def lift(self, n: int):
        """The model as a lifted operator over n samples; for trials back to back the circulant, the response
        to the change repeated in every trial after it (learn.correction)."""
        return LiftedModel(self.model, n, self.back_to_back is not None, self.back_to_back or 0,
                           hold=self.target == "u_ff")

    def lifted_for(self, n: int):
        """lift(n), kept while the trial length stays n."""
        if self.lifted is None or self.lifted.n != n:
            self.lifted = self.lift(n)
        return self.lifted

    def step(self, e: np.ndarray) -> np.ndarray:
        """d of the normal equations above, shape of e."""
        lifted = self.lifted_for(len(e))
        rhs = -lifted.adjoint(e) - self.r * self.correction
        try:
            return lifted.solve(rhs, self.s + self.r, rtol=self.rtol)
        except RuntimeError as e:       # the method stops with its best reference, the run goes on
            raise LearningStopped(f"the norm-optimal update failed: {e}; a larger s (now {self.s:g}) converges "
                                  "in fewer iterations") from None

    def _gram_inverse(self, freqs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(G, (G^H G + (s + r) I)^-1) at freqs: (F,) each for a single channel, (F, k, k) for a model
        whose response is a k x k matrix per frequency (ident.coupled)."""
        g = self.model.response(freqs)
        if g.ndim == 1:
            return g, 1.0 / (np.abs(g) ** 2 + self.s + self.r)
        gh = np.conj(np.swapaxes(g, -1, -2))
        return g, np.linalg.inv(gh @ g + (self.s + self.r) * np.eye(g.shape[-1]))

    def l_response(self, freqs: np.ndarray) -> np.ndarray:
        """The long-trial equivalent L = (G^H G + s + r)^-1 G^H of the model G (G* / (|G|^2 + s + r)
        for one channel)."""
        g, inv = self._gram_inverse(freqs)
        return inv * np.conj(g) if g.ndim == 1 else inv @ np.conj(np.swapaxes(g, -1, -2))

    def leak(self, freqs: np.ndarray) -> np.ndarray:
        """r (G^H G + s + r)^-1: the r term's pull of the correction towards 0."""
        return self.r * self._gram_inverse(freqs)[1]
