"""The learning loop, one for every place a stage runs.

After each iteration (a run of the plant FMU, a recorded trial of a real stage) the loop is handed what
was played and what was measured, as a roles.IterationRecord with its metrics, and decides:

- the best so far (lowest e_rms), whose command is kept whatever happens next;
- converged: e_rms below the threshold (Section 5.3 iii): this command is kept, learning ends;
- stopped: the error grew beyond `max_growth` times the best so far, or the learner gave up
  (roles.LearningStopped: its divergence guard, NaN): the best command is played next;
- done: the last iteration (no update is computed);
- otherwise learning: the learner's next command.

Where the iterations come from and what is written of them (iteration files, metrics.json, checkpoints
or trial state, progress lines, reports) belong to the callers: reflearn.master for FMUs stepped by
reflearn, reflearn.trial.session for trials a stage plays from tables.
"""
from __future__ import annotations

from dataclasses import dataclass

from .roles import Command, IterationRecord, LearningStopped


@dataclass
class Outcome:
    """What the loop decided after one iteration."""
    status: str          # learning, converged, stopped or done
    reason: str          # why it converged or stopped ("" while learning)
    command: Command     # what to play next: the learner's, this one (converged) or the best so far (stopped)


class LearningLoop:
    """A learner between iterations, the best so far, and when to stop.

    threshold: converged when e_rms [um] falls below it (0: never). max_growth: stopped when e_rms exceeds
    this times the best so far (None: only the learner's own guard stops it); growth_key names the setting
    in messages. best: (iteration, metrics, command) of the lowest e_rms so far, or None. unit and measure:
    what messages call an iteration ("iteration", "trial") and its e_rms ("e_rms", "contour e_rms")."""

    def __init__(self, learner, threshold: float = 0.0, max_growth: float | None = None,
                 growth_key: str = "max_growth", best: tuple | None = None, unit: str = "iteration",
                 measure: str = "e_rms"):
        self.learner, self.threshold = learner, threshold
        self.max_growth, self.growth_key = max_growth, growth_key
        self.best, self.unit, self.measure = best, unit, measure

    def start(self, t, x_d, first: Command) -> Command:
        """The command of iteration 1, from the generator's."""
        return self.learner.start(t, x_d, first)

    def after(self, record: IterationRecord, last: bool = False) -> Outcome:
        """The decision after iteration record.iteration (last: no iteration follows it)."""
        j, m = record.iteration, record.metrics
        played = Command(record.x_r, record.u_ff)
        before = self.best
        if before is None or m["e_rms"] < before[1]["e_rms"]:
            self.best = (j, m, played)
        if self.max_growth is not None and before is not None and m["e_rms"] > self.max_growth * before[1]["e_rms"]:
            return Outcome("stopped", f"{self.measure} {m['e_rms']:.4g} um in {self.unit} {j} grew beyond "
                           f"{self.max_growth:g} x the best so far ({before[1]['e_rms']:.4g} um, {self.unit} "
                           f"{before[0]}, {self.growth_key})", self.best[2])
        if self.threshold > 0 and m["e_rms"] < self.threshold:
            self.best = (j, m, played)
            return Outcome("converged", f"e_rms {m['e_rms']:.4g} um below the threshold {self.threshold:g} um",
                           played)
        if last:
            return Outcome("done", "", played)
        try:
            return Outcome("learning", "", self.learner.update(record))
        except LearningStopped as e:
            return Outcome("stopped", str(e), self.best[2])

