"""What the model-based learners share: a correction c learnt on top of the first command,

    c_{j+1} = Q (c_j + step(e_j)),   e = x - x_d [um],

with c = x_r - x_r^1 [um] (target "x_r") or c = u_ff [V] (target "u_ff"), Q the zero-phase
low-pass of reflearn.signals (q_cutoff [Hz], 0: none; "auto", the default: see `q_cutoff`), the divergence guard, and the predicted
convergence |Q (1 - L G)| of learn.convergence from the identified model (ident.model). A
subclass gives `step` (the learning filter applied to e, shape (N,) -> (N,)) and
`l_response` (that filter's frequency response L, for the prediction). The arithmetic is
elementwise and Q runs along time (axis 0), so a subclass whose model maps (N, k) arrays (the
cross-axis ILC of learn/ilc_cross.py: read_model, check_model) uses start/update/state as they are.

`back_to_back` (set by the master for a continuous run: the samples of return move between trials, None for
trials from rest): each trial starts in the state the last one left, so a change d of the command reaches into
the next trial through the model's tail, H d = G_s d - T d (G_s the steady-state lifted model of trials played
back to back, ident.lifted's periodic one; T the Toeplitz one from rest). The update then learns from the error
the next trial would show with no further change, e_j + H d_{j-1} (the last change carried in; trial 1's is its
whole command, against the rest before it; of a trial of several cycles, whose first alone lacks it, the
share that cycle has in the mean learnt from), on G_s (the change repeated in every trial after it), with Q
circular where no return move breaks the repetition. On a steady 100 Hz triangle scan of 10 periods per trial
(scenarios/periodic_triangle.toml) the combined method then reaches 2.5 nm at trial 10; with the trial-from-rest
forms (commit f71df26) it stalled at 13 nm. Trial 1's change is counted from the stage at rest at x_d's start.
"""
from __future__ import annotations

import numpy as np

from ..ident.lifted import LiftedModel
from ..ident.model import FirModel, load_model
from ..roles import Command, IterationRecord
from . import convergence
from ..axes import single_axis_name
from ..signals import zero_phase_lowpass
from .guard import DivergenceGuard


U_FF_Q_CUTOFF = 1000.0     # [Hz] "auto" on the u_ff channel (CorrectionLearner.q_cutoff says why)
MIN_AUTO_Q = 20.0          # [Hz] the lowest "auto" Q, for a first trial already at the noise floor
# An "auto" Q halves when the error above it grew BACKOFF_GROWTH times in one trial and is BACKOFF_SHARE of the
# trial's error: the loop then is not the identified one there (on the Ki = 3000 stage a 0-60 um, 150 Hz sine
# pumped the 1.8 kHz ring from 54 nm to 0.5, 2.4, 3.8 um over trials 1-4 with Q at the robust 1426 Hz).
BACKOFF_GROWTH = 2.0
BACKOFF_SHARE = 0.05


class CorrectionLearner:
    def __init__(self, sample_time: float, model: str | FirModel, target: str = "x_r",
                 q_cutoff: float | str = convergence.AUTO, patience: int = 3):
        if target not in ("x_r", "u_ff"):
            raise ValueError("target must be 'x_r' or 'u_ff'")
        if q_cutoff != convergence.AUTO and not (isinstance(q_cutoff, (int, float)) and q_cutoff >= 0):
            raise ValueError(f"q_cutoff must be a cutoff >= 0 [Hz] (0: no Q) or {convergence.AUTO!r}, not {q_cutoff!r}")
        self.sample_time, self.target, self._q_cutoff = sample_time, target, q_cutoff
        self.q_choice = None       # robust_cutoff's choice, where q_cutoff is "auto"
        self.model = self.read_model(model)
        self.check_model(self.model, None if model is self.model else model)
        if abs(self.model.sample_time - sample_time) > 1e-12:
            raise ValueError(f"model sample time {self.model.sample_time} s, plant {sample_time} s")
        self.guard = DivergenceGuard(patience)
        self.back_to_back: int | None = None  # return-move samples between trials played back to back (docstring)
        self.last_change = None    # the correction's change at the last update, carried into the next trial
        self.carried_share = 1.0   # the share of the trial's error that lacks the carried change (cycles: master)
        self._prediction = None    # convergence() on the learner's own model, for the Q it was made with

    def read_model(self, model):
        """The learner's model from what was given: a FirModel or its file."""
        return model if isinstance(model, FirModel) else load_model(model)

    def check_model(self, model, name=None) -> None:
        """ValueError unless `model` is of the learner's channel (`name`: how it was given, for the message)."""
        if single_axis_name(model.input) != self.target:      # y_r is axis y's x_r
            what = "the model" if name is None else f"the model {name}"
            raise ValueError(f"{what} is of the channel {model.input} -> x, the learner's target is {self.target}")

    @property
    def q_cutoff(self) -> float:
        """Q's cutoff [Hz] (0: none). "auto": until the first trial, the highest cutoff that keeps the robust
        margin on the identified loop (learn.convergence.robust_cutoff; the subclass's L is complete when this
        is first asked); from the first update on, the lower of that and twice the band of the first trial's
        error above what sensor noise puts there (convergence.error_band: learning beyond it only learns noise)."""
        if self._q_cutoff == convergence.AUTO and self.target == "u_ff":
            # the servo's integrator rejects u_ff at low frequency, where the identification's coherence is low
            # and no low-pass Q can hold a margin: the u_ff learners keep their former fixed 1 kHz
            self._q_cutoff = U_FF_Q_CUTOFF
        if self._q_cutoff == convergence.AUTO:
            self.q_choice = convergence.robust_cutoff(self.model, self.l_response, self.leak)
            self._q_cutoff = self.q_choice["q_cutoff_hz"]
        return self._q_cutoff

    def _fit_q_to_task(self, e: np.ndarray) -> None:
        """At the first update of an "auto" Q: the lower of the robust cutoff and twice the error's band."""
        robust = self.q_cutoff           # an "auto" Q is chosen from the model here, if not asked for before
        if self.q_choice is None or "error_band_hz" in self.q_choice or np.ndim(e) != 1:
            return
        robust = robust or 0.45 / self.sample_time
        band = convergence.error_band(e, self.sample_time, self.model if self.target == "x_r" else None,
                                      below=robust)
        self.q_choice["error_band_hz"] = band
        self._q_cutoff = self.q_choice["q_cutoff_hz"] = min(robust, max(2 * band, MIN_AUTO_Q))

    def _above_q(self, e: np.ndarray) -> float:
        return float(np.std(e - self.lowpass(e, self._q_cutoff)))

    def lowpass(self, x: np.ndarray, cutoff: float) -> np.ndarray:
        """Q at `cutoff` along time; circular for trials back to back with no return move (the correction repeats)."""
        return zero_phase_lowpass(x, cutoff, self.sample_time, axis=0, periodic=self.back_to_back == 0)

    def _back_off_q(self, e: np.ndarray) -> None:
        """An "auto" Q halved (not below MIN_AUTO_Q), and the correction filtered by it, where the error above Q
        grew (BACKOFF_GROWTH, BACKOFF_SHARE); each halving is recorded in q_choice["backoffs"]."""
        if self.q_choice is None or np.ndim(e) != 1 or not self._q_cutoff:
            return
        above, last = self._above_q(e), self.q_choice.get("above_q_um")
        self.q_choice["above_q_um"] = above
        if last is None or above <= BACKOFF_GROWTH * last or above <= BACKOFF_SHARE * float(np.std(e)) or \
                self._q_cutoff <= MIN_AUTO_Q:
            return
        q = max(self._q_cutoff / 2, MIN_AUTO_Q)
        self.q_choice.setdefault("backoffs", []).append({"from_hz": self._q_cutoff, "to_hz": q, "above_q_um": above})
        self._q_cutoff = self.q_choice["q_cutoff_hz"] = q
        self.q_choice["above_q_um"] = self._above_q(e)          # the next trial is compared at the new Q
        self.correction = self.lowpass(self.correction, q)

    @property
    def band_hz(self) -> float:
        """The band [Hz] the learner corrects (0: all): Q's; the master splits the error there."""
        return self.q_cutoff

    def step(self, e: np.ndarray) -> np.ndarray:          # pragma: no cover - abstract
        raise NotImplementedError

    def l_response(self, freqs: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def start(self, t, x_d, first: Command) -> Command:
        self.x_d = np.asarray(x_d, float)
        self.base = Command(np.array(first.x_r, float), None if first.u_ff is None else np.array(first.u_ff, float))
        self.correction = np.zeros_like(self.x_d)
        self.last_change = None
        if self.back_to_back is not None:    # trial 1 starts from rest, x_r held at x_d's start (u_ff at 0): its
            c = self.command()               # command is a change from that, carried into trial 2 like any other
            self.last_change = c.x_r - self.x_d[0] if self.target == "x_r" else \
                (np.zeros_like(self.x_d) if c.u_ff is None else np.array(c.u_ff, float))
        return self.command()

    def command(self) -> Command:
        """The first command plus the correction, on its channel."""
        if self.target == "x_r":
            return Command(self.base.x_r + self.correction, self.base.u_ff)
        u_ff = self.correction if self.base.u_ff is None else self.base.u_ff + self.correction
        return Command(self.base.x_r, u_ff)

    def update(self, record: IterationRecord) -> Command:
        self.guard.check(record.iteration, record.metrics["e_rms"])
        e = record.x - record.x_d
        before = self.correction          # what was played (a Q back-off below changes the correction)
        self._fit_q_to_task(e)
        self._back_off_q(e)
        if self.back_to_back is not None and self.last_change is not None:
            e = e + self.carried_share * self.carried(self.last_change)
        self.correction = self.bound(self.lowpass(self.correction + self.step(e), self.q_cutoff))
        self.last_change = self.correction - before
        return self.command()

    def carried(self, d: np.ndarray) -> np.ndarray:
        """H d: what a change d of the command makes in the next trial, played back_to_back samples after it
        (the steady-state response to d repeated, less d's own response within its trial)."""
        n = len(d)
        steady = LiftedModel(self.model, n, True, self.back_to_back, hold=self.target == "u_ff")
        return steady.apply(d) - LiftedModel(self.model, n).apply(d)

    def bound(self, correction: np.ndarray) -> np.ndarray:
        """The correction as it may be applied (unbounded here; the constrained learner projects)."""
        return correction

    def convergence(self, plant: FirModel | None = None) -> dict:
        """|Q(1 - L G)| with G the learner's model (or `plant`, another stage's model of the same channel):
        its summary. The learner's own prediction is made again only when its Q changed (it costs about 0.3 s,
        and the master asks after every update: an "auto" Q is fitted to trial 1 and may back off)."""
        if plant is None and self._prediction is not None and self._prediction["q_cutoff_hz"] == self.q_cutoff:
            return dict(self._prediction)
        if plant is not None:
            self.check_model(plant)
        f = convergence.frequency_grid(self.sample_time)
        q = convergence.lowpass_response(f, self.q_cutoff, self.sample_time)
        out = convergence.summary(f, convergence.factor(plant or self.model, self.l_response, q, f, leak=self.leak(f)))
        backoffs = (self.q_choice or {}).get("backoffs", [])
        out = {**out, "q_cutoff_hz": self.q_cutoff, "q_chosen": "auto" if self.q_choice else "set",
               **({"q_backoffs": [[b["from_hz"], b["to_hz"]] for b in backoffs]} if backoffs else {})}
        if plant is None:
            self._prediction = out
        return dict(out)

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
             "history": list(self.guard.history), "q_cutoff": self._q_cutoff, "q_choice": self.q_choice}
        if self.base.u_ff is not None:
            s["u_ff0"] = self.base.u_ff.copy()
        if self.last_change is not None:
            s["last_change"] = self.last_change.copy()
        return s

    def set_state(self, state: dict) -> None:
        self.correction, self.x_d = np.array(state["correction"]), np.array(state["x_d"])
        self.base = Command(np.array(state["x_r0"]), None if state.get("u_ff0") is None else np.array(state["u_ff0"]))
        self.guard.history = list(state.get("history", []))
        self.last_change = None if state.get("last_change") is None else np.array(state["last_change"])
        if "q_cutoff" in state:         # (a checkpoint from before "auto" chooses it again from the model)
            self._q_cutoff, self.q_choice = state["q_cutoff"], state["q_choice"]
