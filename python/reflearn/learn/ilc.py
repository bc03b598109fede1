"""P-type iterative learning control, the paper's comparison [46] (learning rate 0.8).

Two forms, with e = x - x_d:
- target = "u_ff" (the paper's form: it alters the control signal):
      u_ff^{j+1}(k) = u_ff^j(k) - L g e^j(k + lead)
  g = `error_to_volts` [V/um] scales the error to volts (default 1 V/um, the stage's inverse
  static gain).
  In a closed loop with integral action this is slow: the PID integrator rejects u_ff at
  low frequency (u_ff -> x behaves like jw / Ki), so the learned voltage is fought by the
  servo, and at higher frequencies the P-type update has no phase lead; L = 0.8 drifts
  upward after a few iterations, which the divergence guard stops.
- target = "x_r" (what users of a closed stage can apply):
      x_r^{j+1}(k) = x_r^j(k) - L e^j(k + lead)
`lead` samples (default 2: the servo's computation delay plus the hold) shift the error to
the sample the update can still influence. `q_cutoff` > 0 adds the usual zero-phase
robustness filter on the update (off by default, as in the paper's P-type law).

Predicted convergence (learn.convergence, `convergence` with an identified model G of the target's
channel, x_r -> x or u_ff -> x): |1 - Q L G| with L = g gain z^lead (g = 1 on x_r). Q on the update
only slows a divergence where Re(L G) < 0 (|1 - q L G| > 1 there for any q > 0); on the bundled
stage the resonance near 2 kHz makes it diverge slowly, as the P-type ILC of Table 4 does late.
`model` (an identified model, or its file) is for that prediction only: the law does not use it.
"""
from __future__ import annotations

import numpy as np

from ..ident.model import FirModel, load_model
from ..roles import Command, IterationRecord, LearningStopped
from . import convergence
from .guard import DivergenceGuard
from ..signals import advance, check_lead, lead_too_long, zero_phase_lowpass


class IlcLearner:
    def __init__(self, sample_time: float, target: str = "x_r", gain: float = 0.8, lead: int = 2,
                 error_to_volts: float = 1.0, q_cutoff: float = 0.0, patience: int = 3,
                 model: str | FirModel | None = None):
        if target not in ("x_r", "u_ff"):
            raise ValueError("target must be 'x_r' or 'u_ff'")
        check_lead(lead)
        self.sample_time, self.target, self.gain, self.lead = sample_time, target, gain, lead
        self.error_to_volts, self.q_cutoff = error_to_volts, q_cutoff
        self.model = None if model is None else model if isinstance(model, FirModel) else load_model(model)
        self.guard = DivergenceGuard(patience)

    def start(self, t, x_d, first: Command) -> Command:
        if why := lead_too_long(self.lead, len(x_d)):
            raise LearningStopped(why)
        self.command = Command(np.array(first.x_r, float),
                               np.zeros_like(x_d, dtype=float) if self.target == "u_ff" and first.u_ff is None
                               else first.u_ff)
        return self.command

    def update(self, record: IterationRecord) -> Command:
        self.guard.check(record.iteration, record.metrics["e_rms"])
        step = self.gain * advance(record.x - record.x_d, self.lead)
        step = zero_phase_lowpass(step, self.q_cutoff, self.sample_time)
        if self.target == "u_ff":
            self.command = Command(self.command.x_r, self.command.u_ff - self.error_to_volts * step)
        else:
            self.command = Command(self.command.x_r - step, self.command.u_ff)
        return self.command

    def l_response(self, freqs: np.ndarray) -> np.ndarray:
        """L(e^{jw}) = g gain e^{j w lead Ts} (g = error_to_volts on u_ff), shape like freqs."""
        g = self.error_to_volts if self.target == "u_ff" else 1.0
        return g * self.gain * np.exp(2j * np.pi * np.asarray(freqs, float) * self.lead * self.sample_time)

    @property
    def band_hz(self) -> float:
        """The band [Hz] the learner corrects (0: all): Q's on the update."""
        return self.q_cutoff

    def convergence(self, plant: FirModel | None = None) -> dict | None:
        """convergence.summary of |1 - Q L G| with G `plant` or the learner's `model` (of the target's
        channel); None when there is neither."""
        g = plant if plant is not None else self.model
        if g is None:
            return None
        return convergence.law_summary(g, self.l_response, self.q_cutoff, "update", self.target)

    @classmethod
    def predict(cls, models: dict, options: dict) -> dict:
        """The registry's prediction hook: models {channel: FirModel}, the method's options (with target)."""
        return convergence.predict(cls, models, options, options.get("target", "x_r"))

    def state(self) -> dict:
        s = {"x_r": self.command.x_r.copy(), "history": list(self.guard.history)}
        if self.command.u_ff is not None:
            s["u_ff"] = self.command.u_ff.copy()
        return s

    def set_state(self, state: dict) -> None:
        self.command = Command(np.array(state["x_r"]), None if state.get("u_ff") is None else np.array(state["u_ff"]))
        self.guard.history = list(state.get("history", []))
