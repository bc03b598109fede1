"""Online learning with many small RBF networks, one per trajectory point (Section 4).

Each point k has its own single-hidden-layer RBFNN, x_r_on(k) = W_k^T S(Z_k) (Eq. 21),
with Gaussian nodes s_j(Z) = exp(-|Z - c_j|^2 / (2 b^2)) (Eq. 13).

Choices (Section 4.5 asks that centres and widths lie in the effective field):
- Input Z_k = (2 (x_d(k) - min x_d) / range - 1, x_d'(k) / max|x_d'|): the task's position
  and velocity in [-1, 1]; fixed per point, since every iteration repeats the same task.
- `nodes` centres per point at Z_k + offsets along the position axis (offsets `spacing`
  apart, centred on Z_k), width `width`: every node is active at its own Z_k, in the
  "effective field" Section 4.5 asks for. Because each network only ever sees its own Z_k,
  S(Z_k) is the same vector for every k (here [0.61, 1, 0.61]): the per-point networks
  differ in their weights, not their activations, and Z matters only through that choice.
- Initialisation by gradient descent on E = (x_init - W^T S)^2 / 2 (Eqs. 35-38, weights
  only; with Z_k fixed the centres and widths need no training), to x_init = x_d (online)
  or x_r_off from the DNN (hybrid).
- Update between iterations by Eq. (22): Delta W_k = -alpha K Q eps(k) S(Z_k), with the
  sliding error eps = e' + alpha e (Eq. 17), e = x - x_d. e is first low-passed without
  phase shift (cut-off `cutoff` Hz) and then differenced: the raw derivative of 2 nm
  sensor noise makes the update diverge near the 2 kHz resonance.

With Z_k fixed, Eq. (22) moves each reference point by -alpha K Q |S(Z_k)|^2 eps(k): a
PD-type update whose gain L = alpha^2 K Q |S|^2 acts on e and whose lead 1/alpha acts on
e'. The paper's alpha = 110, K = 0.04, Q = 1e-4 are in its hardware's units and give
L = 0.084 here with the default 3 nodes (|S|^2 = 1.74): far too slow. Our defaults keep
K = 0.04, put alpha near the closed loop's corner (2 pi 140 Hz = 880 1/s) and choose Q so
that L = 0.8 for the default nodes.
Convergence (Section 4.4, and |1 - L G(jw)| < 1 with G(0) = 1 at low frequency) needs
0 < L < 2; the learner warns when L is outside that range.
"""
from __future__ import annotations

import warnings

import numpy as np

from ..roles import Command, IterationRecord
from .guard import DivergenceGuard
from ..signals import zero_phase_lowpass


class RbfnnLearner:
    def __init__(self, sample_time: float, alpha: float = 880.0, K: float = 0.04, Q: float | None = None,
                 gain: float = 0.8, nodes: int = 3, spacing: float = 0.05, width: float = 0.05,
                 cutoff: float = 300.0, init_rate: float = 0.5, init_tol: float = 1e-9, init_max_epochs: int = 200,
                 patience: int = 3):
        if nodes < 1:
            raise ValueError("nodes must be at least 1")
        if width <= 0 or alpha <= 0 or K <= 0:
            raise ValueError("width, alpha and K must be positive")
        self.sample_time = sample_time
        self.alpha, self.K = alpha, K
        self.nodes, self.spacing, self.width = nodes, spacing, width
        self.cutoff = cutoff
        self.init_rate, self.init_tol, self.init_max_epochs = init_rate, init_tol, init_max_epochs
        self.offsets = (np.arange(nodes) - (nodes - 1) / 2) * spacing
        s2 = float(np.sum(np.exp(-self.offsets ** 2 / (2 * width ** 2)) ** 2))
        self.Q = Q if Q is not None else gain / (alpha ** 2 * K * s2)
        self.learning_gain = alpha ** 2 * K * self.Q * s2
        if not 0 < self.learning_gain < 2:
            warnings.warn(f"RBFNN learning gain alpha^2 K Q |S|^2 = {self.learning_gain:.3g} is outside (0, 2): "
                          "the update cannot converge (Section 4.4)", stacklevel=2)
        self.guard = DivergenceGuard(patience)

    # ---- the networks ----
    def features(self, t: np.ndarray, x_d: np.ndarray) -> np.ndarray:
        """Z_k, shape (N, 2): normalised position and velocity of the task."""
        span = max(np.ptp(x_d), 1e-12)
        pos = 2 * (x_d - x_d.min()) / span - 1
        vel = np.gradient(x_d, self.sample_time)
        vel = vel / max(np.max(np.abs(vel)), 1e-12)
        return np.column_stack([pos, vel])

    def activations(self, Z: np.ndarray) -> np.ndarray:
        """S(Z_k), shape (N, nodes), with centres c_kj = Z_k + (offset_j, 0) (Eq. 13).

        |Z_k - c_kj| = |offset_j| whatever Z_k is, so every row is the same vector
        exp(-offset_j^2 / (2 width^2)): Z only places the centres. Written in Eq. (13)'s form
        so that other centre choices drop in here."""
        centres = Z[:, None, :] + np.stack([self.offsets, np.zeros_like(self.offsets)], axis=-1)[None]
        d2 = np.sum((Z[:, None, :] - centres) ** 2, axis=-1)
        return np.exp(-d2 / (2 * self.width ** 2))

    def reference(self) -> np.ndarray:
        return np.einsum("kj,kj->k", self.W, self.S)

    def fit_initial(self, target: np.ndarray) -> int:
        """Gradient descent of Eqs. (36)-(38) on the weights until W^T S = target; returns epochs."""
        self.W = np.zeros_like(self.S)
        s2 = np.sum(self.S ** 2, axis=1, keepdims=True)
        for epoch in range(1, self.init_max_epochs + 1):
            residual = target - self.reference()
            if np.max(np.abs(residual)) <= self.init_tol * max(1.0, np.max(np.abs(target))):
                return epoch - 1
            self.W += self.init_rate / s2 * residual[:, None] * self.S   # gamma = rate / |S|^2 per point
        raise RuntimeError(f"RBFNN initialisation did not converge in {self.init_max_epochs} epochs")

    # ---- the learner interface ----
    def start(self, t, x_d, first: Command) -> Command:
        self.S = self.activations(self.features(t, x_d))
        self.init_epochs = self.fit_initial(np.asarray(first.x_r, float))
        self.u_ff = first.u_ff
        return Command(self.reference(), self.u_ff)

    def sliding_error(self, record: IterationRecord) -> np.ndarray:
        """eps = e' + alpha e (Eq. 17) of the low-passed error: differencing raw 2 nm sensor noise at
        10 kHz gives ~30 um/s of noise, and a causal filter would add phase lag."""
        e = zero_phase_lowpass(record.x - record.x_d, self.cutoff, self.sample_time)
        return np.gradient(e, self.sample_time) + self.alpha * e

    def update(self, record: IterationRecord) -> Command:
        self.guard.check(record.iteration, record.metrics["e_rms"])
        eps = self.sliding_error(record)
        self.W += -self.alpha * self.K * self.Q * eps[:, None] * self.S        # Eq. (22)
        return Command(self.reference(), self.u_ff)

    # ---- state, for checkpoints and the FMU form ----
    def state(self) -> dict:
        s = {"W": self.W.copy(), "S": self.S.copy(), "history": list(self.guard.history)}
        if self.u_ff is not None:
            s["u_ff"] = np.array(self.u_ff)
        return s

    def set_state(self, state: dict) -> None:
        self.W, self.S = np.array(state["W"]), np.array(state["S"])
        self.u_ff = state.get("u_ff")
        self.guard.history = list(state.get("history", []))
