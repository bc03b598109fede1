"""The FIR model over one trial as a lifted operator: the N x N lower-triangular Toeplitz matrix G
(G[k, i] = h[k - i]) applied through FFTs, never formed, and regularised least squares with it
solved by conjugate gradients. Memory O(N), each product O(N log N): 100,000 samples cost
milliseconds per product where a dense G would take 80 GB."""
from __future__ import annotations

import numpy as np
from scipy.sparse.linalg import LinearOperator, cg

from .model import FirModel


class LiftedModel:
    """y = G u over N samples from rest (u, y of shape (N,)), with G' for the adjoint."""

    def __init__(self, model: FirModel, n: int):
        self.n, self.taps = n, np.asarray(model.taps, float)
        self.n_fft = int(2 ** np.ceil(np.log2(n + len(self.taps))))
        self.spectrum = np.fft.rfft(self.taps, self.n_fft)

    def apply(self, u: np.ndarray) -> np.ndarray:
        """G u: the model's response over the trial, shape (N,)."""
        return np.fft.irfft(self.spectrum * np.fft.rfft(u, self.n_fft), self.n_fft)[:self.n]

    def adjoint(self, y: np.ndarray) -> np.ndarray:
        """G' y (G' = J G J for a Toeplitz G, J the reversal): the time-reversed filter, shape (N,)."""
        return self.apply(np.asarray(y, float)[::-1])[::-1]

    def solve(self, rhs: np.ndarray, weight: float, rtol: float = 1e-8, maxiter: int = 500, extra=None,
              x0: np.ndarray | None = None) -> np.ndarray:
        """u with (G'G + weight I + E) u = rhs, by conjugate gradients (symmetric positive definite for
        weight > 0 and E positive semi-definite); `extra`: v -> E v (none: E = 0), `x0` a warm
        start; raises RuntimeError if CG does not reach rtol."""
        def matvec(v):
            out = self.adjoint(self.apply(v)) + weight * v
            return out if extra is None else out + extra(v)
        op = LinearOperator((self.n, self.n), matvec=matvec, dtype=float)
        u, info = cg(op, rhs, x0=x0, rtol=rtol, maxiter=maxiter)
        if info != 0:
            raise RuntimeError(f"conjugate gradients did not converge in {maxiter} iterations (info {info})")
        return u

    def inverse(self, target: np.ndarray, weight: float) -> np.ndarray:
        """argmin_u |G u - target|^2 + weight |u - target|^2: a regularised inverse with full preview
        (the whole target is known), shape (N,)."""
        target = np.asarray(target, float)
        return self.solve(self.adjoint(target) + weight * target, weight)
