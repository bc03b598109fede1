"""Learning safety: stop a learner whose error grows or turns NaN (the master keeps the best)."""
from __future__ import annotations

import math
import statistics

from ..roles import LearningStopped

FLOOR_BAND = 1.5      # e_rms up to this times the noise floor is noise, not divergence (DivergenceGuard.floor)


class DivergenceGuard:
    """Raise LearningStopped when e_rms is not finite, or when the learner diverges or drifts:

    - growth: e_rms grew by more than `growth` (2 %) `patience` iterations in a row (a fast divergence);
    - drift: the level of e_rms, the median of the last `patience` iterations, is more than `drift` (10 %)
      above the lowest level so far. A slow drift need not grow every iteration: on the bundled stage with
      the stiffer servo (Ki = 3000) the RBFNN without its robustness filter went 54.8, 55.7, 62.2, 62.7 nm
      (iterations 4-7) and on to 122 nm at iteration 31 with noise-sized dips, which the growth rule
      alone let through; the drift rule stops it at iteration 7, three after its best.

    The median makes one noisy iteration count for nothing: there, with sensor noise exciting its 1.8 kHz
    resonance, the same reference gives e_rms from 51.0 to 57.5 nm for five noise seeds, and a learner that
    does not drift (the RBFNN with its filter) moves between 48 and 58 nm; its level stays within the 10 %
    (31 iterations measured). On the nominal stage e_rms at the 2 nm floor moves by about 2 %. A drift
    slower than that noise cannot be told from it in a few iterations: the guard is the backstop, the
    learners' robustness filters are what keeps them from drifting.

    `floor` [um] (0: none; the master sets the noise floor for a continuous run's model-based learners): an e_rms
    within FLOOR_BAND times it never counts as growing or drifting. At the floor e_rms moves by a few % each
    iteration, and over hundreds of iterations three growths in a row and a low median are bound to come:
    without it (commit 8d14092), a 10 Hz scan learnt per period (scenarios/long_scan.toml) stopped at period 451
    at 2.29 nm, the floor 2 nm."""

    def __init__(self, patience: int = 3, growth: float = 1.02, drift: float = 1.1):
        if patience < 1:
            raise ValueError("patience must be at least 1")
        if not growth >= 1 or not drift >= 1:
            raise ValueError("growth and drift must be >= 1")
        self.patience = patience
        self.growth, self.drift = growth, drift
        self.history: list[float] = []
        self.floor = 0.0

    def level(self, end: int | None = None) -> float:
        """The median of the `patience` e_rms before history[end] (all of them: the last `patience`)."""
        end = len(self.history) if end is None else end
        return statistics.median(self.history[end - self.patience:end])

    def check(self, iteration: int, e_rms: float) -> None:
        if not math.isfinite(e_rms):
            raise LearningStopped(f"e_rms is {e_rms} at iteration {iteration}")
        self.history.append(e_rms)
        recent = self.history[-(self.patience + 1):]
        if e_rms <= FLOOR_BAND * self.floor:
            return
        if len(recent) == self.patience + 1 and all(b > a * self.growth for a, b in zip(recent, recent[1:])):
            raise LearningStopped(f"e_rms grew for {self.patience} iterations in a row, to {e_rms:.4g} um "
                                  f"at iteration {iteration}: the learning gain is too large for this loop")
        if len(self.history) < self.patience:
            return
        now = self.level()
        if now <= FLOOR_BAND * self.floor:
            return
        lowest = min(self.level(end) for end in range(self.patience, len(self.history) + 1))
        if now > self.drift * lowest:
            raise LearningStopped(f"e_rms drifted: its median over the last {self.patience} iterations, {now:.4g} um "
                                  f"at iteration {iteration}, is {now / lowest:.3g} times its lowest ({lowest:.4g} um): "
                                  "the law is not robust on this loop (a robustness filter q_cutoff, or a smaller "
                                  "gain)")
