"""Online learning with many small RBF networks, one per trajectory point (Section 4).

Each point k has its own single-hidden-layer RBFNN, x_r_on(k) = W_k^T S(Z_k) (Eq. 21),
with Gaussian nodes s_j(Z) = exp(-|Z - c_j|^2 / (2 b^2)) (Eq. 13).

Choices (Section 4.5 asks that centres and widths lie in the effective field):
- Input Z_k = (2 (x_d(k) - min x_d) / range - 1, x_d'(k) / max|x_d'|): the task's position
  and velocity in [-1, 1], the state Eq. (19) writes x_r* of. Section 3 makes the module's
  input the reference x_r_off it modifies and Section 4.1 gives every trajectory point "a
  small RBFNN" of its own; either way Z_k is fixed per point, since every iteration repeats
  the same task.
- `nodes` centres per point at Z_k + offsets along the position axis (offsets `spacing`
  apart, centred on Z_k), width `width`: every node is active at its own Z_k, in the
  "effective field" Section 4.5 asks for. Because each network only ever sees its own Z_k,
  S(Z_k) is the same vector for every k (here [0.61, 1, 0.61]).
- Initialisation by gradient descent on E = (x_init - W^T S)^2 / 2 (Eqs. 35-38, weights
  only; with Z_k fixed the centres and widths need no training), to x_init = x_d (online)
  or x_r_off from the DNN (hybrid).
- Update between iterations by Eq. (22): Delta W_k = -alpha K Q eps(k) S(Z_k), with the
  sliding error eps = e' + alpha e (Eq. 17), e = x - x_d. e is first low-passed without
  phase shift (cut-off `cutoff` Hz) and then differenced: the raw derivative of 2 nm
  sensor noise makes the update diverge near the 2 kHz resonance.
- A robustness filter Q_f on the correction (not in the paper; `q_cutoff` [Hz], 0: none):
  c = x_r - x_init, the reference's departure from the first command, is low-passed without
  phase shift after each update, c <- Q_f c, and the weights are set to represent
  x_init + c (W_k = (x_init(k) + c(k)) S_k / |S_k|^2, which is what the weights are anyway:
  every update moves W_k along S_k).

What the network does here (issue 26): with Z_k fixed, Eq. (22) moves each reference point by
-alpha K Q |S(Z_k)|^2 eps(k), that is

    x_r^{j+1} = x_init + Q_f (x_r^j - x_init - L (e^j + e^j' / alpha)),   L = alpha^2 K Q |S|^2,

a zero-phase-filtered PD-type ILC with the learning gain L and the lead 1/alpha. K, Q, nodes,
spacing and width enter only through that one number: with `gain` (the default) they change
nothing, so values other than their defaults are refused; with `Q` given they are the paper's
parametrisation of L (its alpha = 110, K = 0.04, Q = 1e-4 give L = 0.084 here with the default
3 nodes, |S|^2 = 1.74: far too slow). Our defaults put alpha near the closed loop's corner (2 pi 140 Hz = 880 1/s)
and L = 0.8. A network whose nodes are shared between points (one RBFNN over the task's
state, the reading in which nodes matter) is what Section 4.1 rejects ("bound to learn the
noise and disturbance mean value of the whole trajectory"); measured on the bundled stage, the
best such a network can represent of the converged per-point reference is 14 nm with 625 nodes
over (x_d, x_d') and 3.5 nm with 343 nodes over (x_d, x_d', x_d'') (the per-point law: 2.1 nm,
the noise floor), and Eq. (22) summed over the task learns it far slower.

Convergence (Section 4.4 assumes a loop the law cannot destabilise): the correction converges
where |Q_f (1 - L G)| < 1 (learn.convergence, `convergence` with an identified model G). On a
loop whose resonance puts the phase of L G beyond 90 degrees (the bundled stage with the stiffer
servo Ki = 3000: a +21 dB peak at 1.83 kHz) |1 - L G| exceeds 1 there (1.038) and without Q_f
the reference drifts (54.8 nm at iteration 4, 122 nm at iteration 31); a filter on the update
only (the `cutoff` on e) cannot help, since |1 - q L G| > 1 wherever Re(L G) < 0 for any q > 0.
Q_f on the correction bounds the factor by |Q_f| there. The default q_cutoff = 1500 Hz: on the
nominal stage every cut-off from 500 Hz up gives the unfiltered law's iterations (2.05-2.09 nm from
iteration 6), on the stiffer one none drifts in 31 iterations, and on a 300 Hz sine a lower cut-off
leaves error unlearned (iteration 10: 828 nm at 500 Hz, 221 at 1000, 194 at 1500, 190 unfiltered);
predicted to diverge there from about 3.1 kHz up. docs/method.md has the table.

`model` (an identified x_r -> x model, or its file) is for the prediction only: the law does not
use it; `convergence()` then gives |Q_f (1 - L G)| of that model, which a run records.
"""
from __future__ import annotations

import warnings

import numpy as np

from ..ident.model import FirModel, load_model
from ..roles import Command, IterationRecord
from . import convergence
from .guard import DivergenceGuard
from ..signals import zero_phase_lowpass

NETWORK_DEFAULTS = {"K": 0.04, "nodes": 3, "spacing": 0.05, "width": 0.05}   # the learner FMU's too


def gain_only_changes(values: dict) -> list[str]:
    """The names among K, nodes, spacing, width whose value in `values` is not the default."""
    return [n for n, v in values.items() if n in NETWORK_DEFAULTS and v != NETWORK_DEFAULTS[n]]


def gain_only_message(names: list[str]) -> str:
    """Why K, nodes, spacing or width other than their defaults are refused while Q is unset."""
    listed = ", ".join(names)
    return (f"{listed}: with Q unset, `gain` is the learning gain L = alpha^2 K Q |S|^2 and {listed} change nothing "
            "(with fixed Z_k the per-point networks update x_r by -L (e + e'/alpha)); give Q to set L the paper's "
            "way, or leave them at their defaults (K 0.04, nodes 3, spacing 0.05, width 0.05)")
GAIN_DEFAULT = 0.8
Q_CUTOFF_DEFAULT = 1500.0     # [Hz] measured: docs/method.md, "The RBFNN is a PD-type ILC"


class RbfnnLearner:
    def __init__(self, sample_time: float, alpha: float = 880.0, K: float = 0.04, Q: float | None = None,
                 gain: float | None = None, nodes: int = 3, spacing: float = 0.05, width: float = 0.05,
                 cutoff: float = 300.0, q_cutoff: float = Q_CUTOFF_DEFAULT, init_rate: float = 0.5,
                 init_tol: float = 1e-9, init_max_epochs: int = 200, patience: int = 3,
                 model: str | FirModel | None = None):
        if int(nodes) != nodes or nodes < 1:
            raise ValueError("nodes must be a whole number, at least 1")
        if not (width > 0 and alpha > 0 and K > 0):
            raise ValueError("width, alpha and K must be positive")
        if not (spacing >= 0 and cutoff >= 0 and q_cutoff >= 0):
            raise ValueError("spacing, cutoff and q_cutoff must not be negative (cutoff, q_cutoff 0: no filter)")
        changed = gain_only_changes({"K": K, "nodes": nodes, "spacing": spacing, "width": width})
        if Q is None and changed:
            raise ValueError(gain_only_message(changed))
        if Q is not None and gain is not None:
            raise ValueError("gain and Q both set the learning gain L = alpha^2 K Q |S|^2: give one")
        for name, fc in (("cutoff", cutoff), ("q_cutoff", q_cutoff)):
            if fc >= 0.5 / sample_time:
                raise ValueError(f"{name} = {fc:g} Hz is at or above the Nyquist frequency {0.5 / sample_time:g} Hz")
        self.sample_time = sample_time
        self.alpha, self.K = alpha, K
        self.nodes, self.spacing, self.width = int(nodes), spacing, width
        self.cutoff, self.q_cutoff = cutoff, q_cutoff
        self.init_rate, self.init_tol, self.init_max_epochs = init_rate, init_tol, init_max_epochs
        self.offsets = (np.arange(self.nodes) - (self.nodes - 1) / 2) * spacing
        s2 = float(np.sum(np.exp(-self.offsets ** 2 / (2 * width ** 2)) ** 2))
        scale = alpha * alpha * K * s2          # not alpha ** 2: that raises OverflowError past 1e154
        if not 0 < scale < float("inf"):
            raise ValueError(f"alpha = {alpha:g}, K = {K:g}, width = {width:g}: alpha^2 K |S|^2 = {scale:g} is out of "
                             "range (the learning gain is L = alpha^2 K Q |S|^2)")
        self.Q = Q if Q is not None else (GAIN_DEFAULT if gain is None else gain) / scale
        self.learning_gain = scale * self.Q
        if not 0 < self.learning_gain < 2:
            warnings.warn(f"RBFNN learning gain alpha^2 K Q |S|^2 = {self.learning_gain:.3g} is outside (0, 2): "
                          "the update cannot converge (Section 4.4)", stacklevel=2)
        self.model = None if model is None else model if isinstance(model, FirModel) else load_model(model)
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
        self.x_init = np.array(first.x_r, float)
        self.init_epochs = self.fit_initial(self.x_init)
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
        if self.q_cutoff > 0:            # Q_f on the correction; the weights then represent x_init + Q_f c
            c = zero_phase_lowpass(self.reference() - self.x_init, self.q_cutoff, self.sample_time)
            self.W = ((self.x_init + c) / np.sum(self.S ** 2, axis=1))[:, None] * self.S
        return Command(self.reference(), self.u_ff)

    # ---- the prediction ----
    def l_response(self, freqs: np.ndarray) -> np.ndarray:
        """L(e^{jw}) of the update x_r -= L e: L |B_cutoff|^2 (1 + j sin(w Ts) / (alpha Ts)), the zero-phase
        low-pass on e and np.gradient's central difference, shape like freqs (complex)."""
        f = np.asarray(freqs, float)
        lead = 1 + 1j * np.sin(2 * np.pi * f * self.sample_time) / (self.alpha * self.sample_time)
        return self.learning_gain * convergence.lowpass_response(f, self.cutoff, self.sample_time) * lead

    @property
    def band_hz(self) -> float:
        """The band [Hz] the learner corrects (0: all): its error filter's or Q_f's cutoff, the lower."""
        return min((c for c in (self.cutoff, self.q_cutoff) if c > 0), default=0.0)

    def convergence(self, plant: FirModel | None = None) -> dict | None:
        """convergence.summary of |Q_f (1 - L G)| with G `plant` or the learner's `model` (an x_r -> x model);
        None when there is neither."""
        g = plant if plant is not None else self.model
        if g is None:
            return None
        return convergence.law_summary(g, self.l_response, self.q_cutoff, "correction", "x_r")

    @classmethod
    def predict(cls, models: dict, options: dict) -> dict:
        """The registry's prediction hook: models {channel: FirModel} (x_r needed), the method's options."""
        return convergence.predict(cls, models, options, "x_r")

    # ---- state, for checkpoints and the FMU form ----
    def state(self) -> dict:
        s = {"W": self.W.copy(), "S": self.S.copy(), "x_init": self.x_init.copy(), "history": list(self.guard.history)}
        if self.u_ff is not None:
            s["u_ff"] = np.array(self.u_ff)
        return s

    def set_state(self, state: dict) -> None:
        self.W, self.S = np.array(state["W"]), np.array(state["S"])
        # a checkpoint from before the correction filter: x_init was not kept (only q_cutoff = 0 reproduces it)
        self.x_init = np.array(state["x_init"]) if "x_init" in state else self.reference()
        self.u_ff = state.get("u_ff")
        self.guard.history = list(state.get("history", []))
