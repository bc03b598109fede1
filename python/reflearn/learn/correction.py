"""What the model-based learners share: a correction c learnt on top of the first command,

    c_{j+1} = Q (c_j + step(e_j)),   e = x - x_d [um],

with c = x_r - x_r^1 [um] (target "x_r") or c = u_ff [V] (target "u_ff"), Q the zero-phase
low-pass of reflearn.signals (q_cutoff [Hz], 0: none), the divergence guard, and the predicted
convergence |Q (1 - L G)| of learn.convergence from the identified model (ident.model). A
subclass gives `step` (the learning filter applied to e, shape (N,) -> (N,)) and
`l_response` (that filter's frequency response L, for the prediction). The arithmetic is
elementwise and Q runs along time (axis 0), so a subclass whose model maps (N, k) arrays (the
cross-axis ILC of learn/ilc_cross.py: read_model, check_model) uses start/update/state as they are.
"""
from __future__ import annotations

import numpy as np

from ..ident.model import FirModel, load_model
from ..roles import Command, IterationRecord
from . import convergence
from ..axes import single_axis_name
from ..signals import zero_phase_lowpass
from .guard import DivergenceGuard


class CorrectionLearner:
    def __init__(self, sample_time: float, model: str | FirModel, target: str = "x_r", q_cutoff: float = 0.0,
                 patience: int = 3):
        if target not in ("x_r", "u_ff"):
            raise ValueError("target must be 'x_r' or 'u_ff'")
        self.sample_time, self.target, self.q_cutoff = sample_time, target, q_cutoff
        self.model = self.read_model(model)
        self.check_model(self.model, None if model is self.model else model)
        if abs(self.model.sample_time - sample_time) > 1e-12:
            raise ValueError(f"model sample time {self.model.sample_time} s, plant {sample_time} s")
        self.guard = DivergenceGuard(patience)

    def read_model(self, model):
        """The learner's model from what was given: a FirModel or its file."""
        return model if isinstance(model, FirModel) else load_model(model)

    def check_model(self, model, name=None) -> None:
        """ValueError unless `model` is of the learner's channel (`name`: how it was given, for the message)."""
        if single_axis_name(model.input) != self.target:      # y_r is axis y's x_r
            what = "the model" if name is None else f"the model {name}"
            raise ValueError(f"{what} is of the channel {model.input} -> x, the learner's target is {self.target}")

    def step(self, e: np.ndarray) -> np.ndarray:          # pragma: no cover - abstract
        raise NotImplementedError

    def l_response(self, freqs: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def start(self, t, x_d, first: Command) -> Command:
        self.x_d = np.asarray(x_d, float)
        self.base = Command(np.array(first.x_r, float), None if first.u_ff is None else np.array(first.u_ff, float))
        self.correction = np.zeros_like(self.x_d)
        return self.command()

    def command(self) -> Command:
        """The first command plus the correction, on its channel."""
        if self.target == "x_r":
            return Command(self.base.x_r + self.correction, self.base.u_ff)
        u_ff = self.correction if self.base.u_ff is None else self.base.u_ff + self.correction
        return Command(self.base.x_r, u_ff)

    def update(self, record: IterationRecord) -> Command:
        self.guard.check(record.iteration, record.metrics["e_rms"])
        self.correction = self.bound(zero_phase_lowpass(self.correction + self.step(record.x - record.x_d),
                                                        self.q_cutoff, self.sample_time, axis=0))
        return self.command()

    def bound(self, correction: np.ndarray) -> np.ndarray:
        """The correction as it may be applied (unbounded here; the constrained learner projects)."""
        return correction

    def convergence(self, plant: FirModel | None = None) -> dict:
        """|Q(1 - L G)| with G the learner's model (or `plant`, another stage's model of the same channel):
        its summary."""
        if plant is not None:
            self.check_model(plant)
        f = convergence.frequency_grid(self.sample_time)
        q = convergence.lowpass_response(f, self.q_cutoff, self.sample_time)
        return convergence.summary(f, convergence.factor(plant or self.model, self.l_response, q, f,
                                                         leak=self.leak(f)))

    @classmethod
    def predict(cls, models: dict, options: dict) -> dict:
        """The registry's prediction hook: the learner on the identified model of its target's channel
        (models {channel: FirModel}; options the method's, without `model`)."""
        return convergence.predict(cls, models, options, options.get("target", "x_r"))

    def leak(self, freqs: np.ndarray) -> np.ndarray | float:
        """The share of the correction the law takes off each iteration, by frequency (none here)."""
        return 0.0

    def state(self) -> dict:
        s = {"correction": self.correction.copy(), "x_d": self.x_d.copy(), "x_r0": self.base.x_r.copy(),
             "history": list(self.guard.history)}
        if self.base.u_ff is not None:
            s["u_ff0"] = self.base.u_ff.copy()
        return s

    def set_state(self, state: dict) -> None:
        self.correction, self.x_d = np.array(state["correction"]), np.array(state["x_d"])
        self.base = Command(np.array(state["x_r0"]), None if state.get("u_ff0") is None else np.array(state["u_ff0"]))
        self.guard.history = list(state.get("history", []))
