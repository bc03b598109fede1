"""Cross-axis norm-optimal ILC: learn/ilc_norm_optimal.py's law on all axes of a multi-axis stage at
once, with the identified k x k closed loop (ident.coupled) instead of one channel per axis.

On the stacked (N k) vector of the references' corrections c = x_r - x_r^1 [um] ((N, k) arrays, the
columns in the model's axis order) and the errors e = x - x_d [um],

    (G'G + (s + r) I) d = -G' e_j - r c_j,      c_{j+1} = Q (c_j + d),

G the block operator whose block (i, j) is the lifted FIR model of reference j -> position i
(ident.lifted.LiftedCoupled): G'G couples the axes, so the correction of X also takes off the error
that X's motion causes on Y through the coupling. Solved by conjugate gradients over N k; Q the
zero-phase low-pass per axis (q_cutoff [Hz]); the divergence guard on record.metrics["e_rms"]. The
long-trial prediction is the spectral radius of Q (I - L G - leak) over frequency, L = (G^H G + s + r)^-1
G^H (convergence()). Everything else (start, update, state) is CorrectionLearner's.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..ident.coupled import CoupledModel
from ..roles import Command
from .ilc_norm_optimal import NormOptimalIlcLearner


class CrossAxisIlcLearner(NormOptimalIlcLearner):
    def __init__(self, sample_time: float, model, s: float = 0.05, r: float = 0.0, q_cutoff: float = 1000.0,
                 patience: int = 3, rtol: float = 1e-6):
        if q_cutoff == "auto":
            raise ValueError("q_cutoff = 'auto' chooses Q on a single-axis model; give the cross-axis learner a "
                             "cutoff [Hz] (default 1000)")
        super().__init__(sample_time, model, "x_r", s=s, r=r, q_cutoff=q_cutoff, patience=patience, rtol=rtol)

    def read_model(self, model):
        """A CoupledModel, or its folder (or coupled.json) read; anything else as given (check_model says why not)."""
        return CoupledModel.load(model) if isinstance(model, (str, Path)) else model

    def check_model(self, model, name=None) -> None:
        """ValueError unless `model` is a CoupledModel (of the same axes as the learner's own, for a
        model given to convergence())."""
        if not isinstance(model, CoupledModel):
            raise ValueError(f"the cross-axis learner needs a CoupledModel (ident.coupled), got {type(model).__name__}")
        own = getattr(self, "model", model)
        if model.axes != own.axes:
            raise ValueError(f"a model of the axes {model.axes} cannot predict a learner of the axes {own.axes}")

    def lift(self, n: int):
        return self.model.lifted(n)

    def start(self, t, x_d, first: Command) -> Command:
        shape = np.shape(x_d)
        if len(shape) != 2 or shape[1] != self.model.k:
            raise ValueError(f"x_d has shape {shape}; the model's {self.model.k} axes {self.model.axes} need (N, "
                             f"{self.model.k})")
        if np.shape(first.x_r) != shape:
            raise ValueError(f"the first x_r has shape {np.shape(first.x_r)}, x_d {shape}")
        return super().start(t, x_d, first)
