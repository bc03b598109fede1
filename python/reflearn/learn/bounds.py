"""Bounds on a reference: its range [low, high] [um] and rate |x(k+1) - x(k)| <= max_rate Ts [um per
sample], the projection-like repair that always satisfies both, and the ADMM that minimises the
norm-optimal ILC cost under them.

Why ADMM (and not a dense QP solver): the cost |e + G d|^2 + s |d|^2 has the lifted FIR model G
of 20,000-100,000 samples, which a QP solver would need as an N x N matrix (and the rate bounds
as an N x N difference matrix). ADMM splits the constraints off as z = A x, A = [I; D] (D the
first difference), so each iteration is one symmetric positive definite solve with G'G + s I +
rho A'A by conjugate gradients through FFT products (ident.lifted, matrix-free), and a clip of z
onto its boxes. It converges for any rho > 0 (the problem is convex), and warm starts across
iterations. Its result is only asymptotically feasible, so `repair` makes it exactly feasible.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..ident.lifted import LiftedModel


@dataclass(frozen=True)
class Bounds:
    low: float                  # [um]
    high: float                 # [um]
    max_step: float             # [um per sample]: max_rate [um/s] times the sample time

    def __post_init__(self):
        if not self.low < self.high or not self.max_step > 0:
            raise ValueError(f"bounds need low < high and max_rate > 0, got {self}")

    def repair(self, x: np.ndarray) -> np.ndarray:
        """The nearest-in-order feasible sequence, shape (N,): a forward pass that limits each step
        to +-max_step from the (feasible) previous sample, then clips to the range; clipping a
        sample towards a range that holds its predecessor never lengthens the step, so the result
        satisfies both bounds exactly. A sequence that already does is returned unchanged."""
        out = np.array(x, float)
        out[0] = min(max(out[0], self.low), self.high)
        for k in range(1, len(out)):
            step = min(max(out[k] - out[k - 1], -self.max_step), self.max_step)
            out[k] = min(max(out[k - 1] + step, self.low), self.high)
        return out

    def violation(self, x: np.ndarray) -> float:
        """The largest excess over either bound [um], 0 when inside."""
        x = np.asarray(x, float)
        return float(max(0.0, np.max(x) - self.high, self.low - np.min(x), np.max(np.abs(np.diff(x))) - self.max_step))


def _a(x: np.ndarray) -> np.ndarray:
    return np.concatenate([x, np.diff(x)])


def _a_adjoint(y: np.ndarray, n: int) -> np.ndarray:
    v, dv = y[:n], y[n:]
    return v + np.concatenate([[0.0], dv]) - np.concatenate([dv, [0.0]])


def bounded_step(lifted: LiftedModel, e: np.ndarray, base: np.ndarray, bounds: Bounds, s: float,
                 rho: float = 1.0, iterations: int = 40) -> np.ndarray:
    """d minimising |e + G d|^2 + s |d|^2 with base + d inside `bounds` (ADMM, scaled form), shape (N,).
    e [um] the error of the last trial, base [um] the reference it ran with (both (N,))."""
    n = len(e)
    lo = np.concatenate([np.full(n, bounds.low), np.full(n - 1, -bounds.max_step)])
    hi = np.concatenate([np.full(n, bounds.high), np.full(n - 1, bounds.max_step)])
    gte = lifted.adjoint(e)
    d = np.zeros(n)
    z = np.clip(_a(base), lo, hi)
    w = np.zeros(2 * n - 1)
    ata = lambda v: (rho / 2) * _a_adjoint(_a(v), n)              # noqa: E731
    for _ in range(iterations):
        rhs = -gte - (rho / 2) * _a_adjoint(_a(base) - z + w, n)
        d = lifted.solve(rhs, s, rtol=1e-6, extra=ata, x0=d)
        ax = _a(base + d)
        z = np.clip(ax + w, lo, hi)
        w += ax - z
    return d
