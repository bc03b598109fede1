"""Learning safety: stop a learner whose error grows or turns NaN (the master keeps the best)."""
from __future__ import annotations

import math

from ..roles import LearningStopped


class DivergenceGuard:
    """Raise LearningStopped when e_rms grew by more than `growth` (2 %) `patience` iterations in a
    row, or is not finite. The margin keeps noise-floor fluctuations from counting as growth."""

    def __init__(self, patience: int = 3, growth: float = 1.02):
        if patience < 1:
            raise ValueError("patience must be at least 1")
        self.patience = patience
        self.growth = growth
        self.history: list[float] = []

    def check(self, iteration: int, e_rms: float) -> None:
        if not math.isfinite(e_rms):
            raise LearningStopped(f"e_rms is {e_rms} at iteration {iteration}")
        self.history.append(e_rms)
        recent = self.history[-(self.patience + 1):]
        if len(recent) == self.patience + 1 and all(b > a * self.growth for a, b in zip(recent, recent[1:])):
            raise LearningStopped(f"e_rms grew for {self.patience} iterations in a row, to {e_rms:.4g} um "
                                  f"at iteration {iteration}: the learning gain is too large for this loop")
