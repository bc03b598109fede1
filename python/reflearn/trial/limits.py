"""Keep a reference inside what the stage can take: its stroke and the rate of x_r.

A learner's next reference is only a proposal: on a real stage a set point outside the
stroke or a jump faster than the stage may follow can damage it. `clamp` first clips x_r to
the stroke, then limits its rate by a slew-rate limiter that follows the clipped signal
(y[k] = y[k-1] + clip(x[k] - y[k-1], -r Ts, r Ts)), so every step of the result is within
max_rate and it stays inside the stroke. It reports where it changed the reference.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Clamped:
    """Where a reference was changed: intervals [t0, t1] [s] for each limit, and the largest change [um]."""
    stroke: list = field(default_factory=list)
    rate: list = field(default_factory=list)
    max_change: float = 0.0

    @property
    def any(self) -> bool:
        return bool(self.stroke or self.rate)

    def describe(self) -> str:
        if not self.any:
            return "not clamped"
        parts = []
        for name, spans in (("stroke", self.stroke), ("rate", self.rate)):
            if spans:
                shown = ", ".join(f"{a:.4g}-{b:.4g} s" for a, b in spans[:5]) + (" ..." if len(spans) > 5 else "")
                parts.append(f"to the {name} limit at {shown}")
        return f"clamped {' and '.join(parts)} (largest change {self.max_change:.4g} um)"

    def to_json(self) -> dict:
        return {"stroke": self.stroke, "rate": self.rate, "max_change_um": self.max_change}


def _spans(mask: np.ndarray, sample_time: float, t0: float = 0.0) -> list:
    if not mask.any():
        return []
    m = np.concatenate([[0], mask.astype(np.int8), [0]])
    d = np.diff(m)
    return [[t0 + a * sample_time, t0 + (b - 1) * sample_time]
            for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1))]


def clamp(x_r: np.ndarray, sample_time: float, stroke: tuple[float, float], max_rate: float,
          tol: float = 1e-12) -> tuple[np.ndarray, Clamped]:
    """x_r [um] within stroke [um] and |dx_r/dt| <= max_rate [um/s]; returns (clamped, where)."""
    x = np.asarray(x_r, float)
    lo, hi = stroke
    clipped = np.clip(x, lo, hi)
    step = max_rate * sample_time
    y = clipped.copy()
    if len(y) and step > 0:
        # the limiter starts at the first clipped value: the stage is at rest there before the table starts
        d = np.diff(clipped)
        if np.any(np.abs(d) > step * (1 + 1e-12)):
            for k in range(1, len(y)):
                y[k] = y[k - 1] + min(max(clipped[k] - y[k - 1], -step), step)
    where = Clamped(_spans(np.abs(clipped - x) > tol, sample_time), _spans(np.abs(y - clipped) > tol, sample_time),
                    float(np.max(np.abs(y - x))) if len(x) else 0.0)
    return y, where
