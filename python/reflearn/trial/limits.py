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
    axes: dict | None = None        # several axes: {axis: its Clamped} (the fields above: all axes together)

    @property
    def any(self) -> bool:
        return bool(self.stroke or self.rate)

    def describe(self) -> str:
        if not self.any:
            return "not clamped"
        if self.axes:
            return "; ".join(f"{a}: {c.describe()}" for a, c in self.axes.items())
        parts = []
        for name, spans in (("stroke", self.stroke), ("rate", self.rate)):
            if spans:
                shown = ", ".join(f"{a:.4g}-{b:.4g} s" for a, b in spans[:5]) + (" ..." if len(spans) > 5 else "")
                parts.append(f"to the {name} limit at {shown}")
        return f"clamped {' and '.join(parts)} (largest change {self.max_change:.4g} um)"

    def to_json(self) -> dict:
        out = {"stroke": self.stroke, "rate": self.rate, "max_change_um": self.max_change}
        if self.axes:
            out["axes"] = {a: c.to_json() for a, c in self.axes.items()}
        return out

    @classmethod
    def from_json(cls, data: dict) -> Clamped:
        axes = {a: cls.from_json(d) for a, d in data["axes"].items()} if data.get("axes") else None
        return cls(data["stroke"], data["rate"], data["max_change_um"], axes)

    @classmethod
    def joined(cls, per_axis: dict) -> Clamped:
        """The Clamped of several axes from each axis's."""
        cs = list(per_axis.values())
        return cls(sorted(s for c in cs for s in c.stroke), sorted(s for c in cs for s in c.rate),
                   max(c.max_change for c in cs), dict(per_axis))


def _spans(mask: np.ndarray, sample_time: float, t0: float = 0.0) -> list:
    if not mask.any():
        return []
    m = np.concatenate([[0], mask.astype(np.int8), [0]])
    d = np.diff(m)
    return [[t0 + a * sample_time, t0 + (b - 1) * sample_time]
            for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1))]


def clamp(x_r: np.ndarray, sample_time: float, stroke: tuple[float, float], max_rate: float,
          tol: float = 1e-12, axes=None) -> tuple[np.ndarray, Clamped]:
    """x_r [um] within stroke [um] and |dx_r/dt| <= max_rate [um/s]; returns (clamped, where). With
    several `axes` (reflearn.axes.Axes), x_r is (N, axes) and each axis is clamped to the same limits."""
    if axes is not None and axes.multi:
        done = [clamp(axes.column(x_r, i), sample_time, stroke, max_rate, tol) for i in range(len(axes.names))]
        return axes.stack([c for c, _ in done]), Clamped.joined(dict(zip(axes.names, (w for _, w in done))))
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
