"""The FIR model over one trial as a lifted operator: the N x N lower-triangular Toeplitz matrix G
(G[k, i] = h[k - i]) applied through FFTs, never formed, and regularised least squares with it
solved by conjugate gradients. Memory O(N), each product O(N log N): 100,000 samples cost
milliseconds per product where a dense G would take 80 GB.

LiftedCoupled is the same for a k x k block of FIR models (ident.coupled: the closed loop of a
multi-axis stage, input axis j's reference -> output axis i's position) on (N, k) arrays: block
(i, j) is channel [i][j]'s Toeplitz matrix, so G'G couples the axes."""
from __future__ import annotations

import numpy as np
from scipy.sparse.linalg import LinearOperator, cg

from ..signals import minimum_jerk_shape
from .model import FirModel


def _fft_length(n: int, taps: int) -> int:
    return int(2 ** np.ceil(np.log2(n + taps)))


ACCEPT = 1e-4      # the relative residual solve() takes where CG stops short of its rtol


class _Lifted:
    """What a lifted operator G over N samples (arrays of shape `shape`) has beside apply/adjoint:
    the regularised normal equations solved by CG on the flattened vector."""
    n: int
    shape: tuple

    def apply(self, u: np.ndarray) -> np.ndarray:       # pragma: no cover - abstract
        raise NotImplementedError

    def adjoint(self, y: np.ndarray) -> np.ndarray:     # pragma: no cover - abstract
        raise NotImplementedError

    def solve(self, rhs: np.ndarray, weight: float, rtol: float = 1e-8, maxiter: int = 500, extra=None,
              x0: np.ndarray | None = None, accept: float = ACCEPT) -> np.ndarray:
        """u with (G'G + weight I + E) u = rhs, by conjugate gradients (symmetric positive definite for
        weight > 0 and E positive semi-definite); `extra`: v -> E v (none: E = 0), `x0` a warm
        start. CG aims at rtol; after maxiter iterations a relative residual up to `accept` is taken (a
        learning update needs no more: norm-optimal ILC with s = 0.005 on the Ki = 3000 stage stopped at
        2.3e-6 against rtol 1e-6), a larger one raises RuntimeError. u, rhs, x0 and v of `extra` have `shape`."""
        shape, size = self.shape, int(np.prod(self.shape))

        def matvec(v):
            v = np.reshape(v, shape)
            out = self.adjoint(self.apply(v)) + weight * v
            return (out if extra is None else out + extra(v)).ravel()
        op = LinearOperator((size, size), matvec=matvec, dtype=float)
        b = np.ravel(rhs)
        u, info = cg(op, b, x0=None if x0 is None else np.ravel(x0), rtol=rtol, maxiter=maxiter)
        if info != 0:
            res = float(np.linalg.norm(matvec(u) - b) / max(np.linalg.norm(b), 1e-300))
            if not res <= accept:
                raise RuntimeError(f"conjugate gradients did not converge in {maxiter} iterations (relative "
                                   f"residual {res:.2g}, {accept:g} accepted)")
        return u.reshape(shape)

    def inverse(self, target: np.ndarray, weight: float) -> np.ndarray:
        """argmin_u |G u - target|^2 + weight |u - target|^2: a regularised inverse with full preview
        (the whole target is known), shape of target."""
        target = np.asarray(target, float)
        return self.solve(self.adjoint(target) + weight * target, weight)


class LiftedModel(_Lifted):
    """y = G u over N samples from rest (u, y of shape (N,)), with G' for the adjoint.

    periodic: u is played trial after trial with no rest between, `gap` samples apart in which the input moves
    from u's last value back to its first along signals.minimum_jerk_shape (a continuous run's return move of
    x_r; hold: it holds its first value instead, as u_ff does there). G
    is then the steady-state response over the trial: the circulant of the taps folded onto the cycle of
    N + gap samples, applied to u extended by that move (E), the trial's samples taken (P): G = P C E, and
    G' = E' C' P'."""

    def __init__(self, model: FirModel, n: int, periodic: bool = False, gap: int = 0, hold: bool = False):
        self.n, self.taps, self.periodic, self.gap = n, np.asarray(model.taps, float), periodic, int(gap)
        self.shape = (n,)
        self.n_fft = n + self.gap if periodic else _fft_length(n, len(self.taps))
        self.spectrum = model.on_fft_grid(self.n_fft)
        # the gap's samples as u[-1] (1 - move) + u[0] move: the return move, or u[0] held
        self.move = np.ones(self.gap) if hold else minimum_jerk_shape(np.arange(1, self.gap + 1) / (self.gap + 1))

    def apply(self, u: np.ndarray) -> np.ndarray:
        """G u: the model's response over the trial, shape (N,)."""
        u = np.asarray(u, float)
        if self.periodic and self.gap:
            u = np.concatenate([u, u[-1] + (u[0] - u[-1]) * self.move])
        return np.fft.irfft(self.spectrum * np.fft.rfft(u, self.n_fft), self.n_fft)[:self.n]

    def adjoint(self, y: np.ndarray) -> np.ndarray:
        """G' y (G' = J G J for a Toeplitz G, J the reversal; E' C' P' for the periodic one)."""
        if not self.periodic:
            return self.apply(np.asarray(y, float)[::-1])[::-1]
        z = np.fft.irfft(np.conj(self.spectrum) * np.fft.rfft(y, self.n_fft), self.n_fft)
        out, moved = z[:self.n].copy(), z[self.n:]
        out[-1] += moved @ (1 - self.move)
        out[0] += moved @ self.move
        return out


class LiftedCoupled(_Lifted):
    """y = G u over N samples from rest for a k x k block of FIR models, u and y of shape (N, k):
    y[:, i] = sum_j G_ij u[:, j], channels[i][j] the FirModel of G_ij."""

    def __init__(self, channels, n: int):
        self.k = len(channels)
        if any(len(row) != self.k for row in channels):
            raise ValueError("the channels must form a square k x k block")
        self.n, self.shape = n, (n, self.k)
        self.n_fft = _fft_length(n, max(len(m.taps) for row in channels for m in row))
        self.spectra = np.array([[np.fft.rfft(np.asarray(m.taps, float), self.n_fft) for m in row]
                                 for row in channels])               # (k, k, n_fft // 2 + 1)

    def _product(self, u: np.ndarray, transpose: bool) -> np.ndarray:
        spectrum = np.fft.rfft(np.asarray(u, float), self.n_fft, axis=0)         # (F, k)
        y = np.einsum("jif,fj->fi" if transpose else "ijf,fj->fi", self.spectra, spectrum)
        return np.fft.irfft(y, self.n_fft, axis=0)[:self.n]

    def apply(self, u: np.ndarray) -> np.ndarray:
        """G u, shape (N, k)."""
        return self._product(u, False)

    def adjoint(self, y: np.ndarray) -> np.ndarray:
        """G' y: block (j, i) is G_ij' = J G_ij J, shape (N, k)."""
        return self._product(np.asarray(y, float)[::-1], True)[::-1]
