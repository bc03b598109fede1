"""The linear-inverse generator: x_r from the identified model of x_r -> x inverted for a new x_d,
with full preview (no learning), the rival of the offline DNN.

    x_r = argmin |G x_r - x_d|^2 + weight |x_r - x_d|^2        (ident.lifted, conjugate gradients)

G is the lifted FIR model over the trajectory (the stage starts at rest, as x_d does). `weight`
keeps x_r near x_d where |G| is small (above the loop's bandwidth, near the FIR's noisy tail);
the inverse is non-causal, so it needs the whole x_d in advance (a preview of the trajectory),
like the DNN's 8-sample look-ahead but without a horizon limit.
"""
from __future__ import annotations

import numpy as np

from ..roles import Command
from .lifted import LiftedModel
from .model import FirModel, load_model


class LinearInverseGenerator:
    def __init__(self, model: str | FirModel, weight: float = 0.01):
        self.model = model if isinstance(model, FirModel) else load_model(model)
        if self.model.input != "x_r":
            raise ValueError(f"the linear inverse needs the x_r -> x model, got {self.model.input} -> x")
        self.weight = weight

    def generate(self, t: np.ndarray, x_d: np.ndarray) -> Command:
        """x_r [um], shape like x_d; x_d taken relative to its first value (the rest position)."""
        x_d = np.asarray(x_d, float)
        lifted = LiftedModel(self.model, len(x_d))
        return Command(x_r=x_d[0] + lifted.inverse(x_d - x_d[0], self.weight))
