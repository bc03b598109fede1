"""Constrained norm-optimal ILC: the cost of learn/ilc_norm_optimal.py,

    min_d |e_j + G d|^2 + s |d|^2   with   x_r = x_r^j + d  in  [low, high] [um],
                                           |x_r(k+1) - x_r(k)| <= max_rate Ts,

solved by ADMM with matrix-free conjugate-gradient steps (learn/bounds.py says why), then the
zero-phase Q and an exact repair onto the bounds: every x_r it hands out is inside them. Target
x_r only (the bounds are the stage's stroke and slew limits on its reference).
"""
from __future__ import annotations

import numpy as np

from ..roles import Command
from .bounds import Bounds, bounded_step
from .ilc_norm_optimal import NormOptimalIlcLearner


class ConstrainedIlcLearner(NormOptimalIlcLearner):
    def __init__(self, sample_time: float, model, low: float, high: float, max_rate: float, s: float = 0.05,
                 q_cutoff: float | str = "auto", patience: int = 3, rho: float = 1.0, admm_iterations: int = 40):
        super().__init__(sample_time, model, "x_r", s=s, r=0.0, q_cutoff=q_cutoff, patience=patience)
        self.bounds = Bounds(float(low), float(high), float(max_rate) * sample_time)
        self.rho, self.admm_iterations = rho, admm_iterations

    @classmethod
    def predict(cls, models: dict, options: dict) -> dict:
        """The registry's prediction hook: the linear law's factor, which the bounds do not change while
        they are inactive (bounds not given are taken as none)."""
        return super().predict(models, {"low": -np.inf, "high": np.inf, "max_rate": np.inf, **options})

    def start(self, t, x_d, first: Command) -> Command:
        super().start(t, x_d, first)
        self.correction = self.bound(self.correction)      # the first command, too, inside the bounds
        return self.command()

    def step(self, e: np.ndarray) -> np.ndarray:
        return bounded_step(self.lifted_for(len(e)), e, self.base.x_r + self.correction, self.bounds, self.s, self.rho,
                            self.admm_iterations)

    def bound(self, correction: np.ndarray) -> np.ndarray:
        """The correction whose x_r = x_r^1 + correction satisfies the bounds exactly."""
        return self.bounds.repair(self.base.x_r + correction) - self.base.x_r
