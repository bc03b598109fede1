"""One single-axis generator or learner per axis of a multi-axis run.

Each axis's part sees that axis alone, as in a single-axis run: its columns of x_d, x_r, u_ff and x,
and its own metrics (metrics.run_metrics' "axes" entry) for its divergence guard. The coupling
between the axes is then a repeating disturbance each axis's learner removes on its own; a learner
across the axes (learn.ilc_cross) uses the identified coupling instead.
"""
from __future__ import annotations

from pathlib import Path

from .axes import Axes
from .roles import Command, IterationRecord


def _joined(axes: Axes, commands: list[Command]) -> Command:
    return Command(axes.stack([c.x_r for c in commands]), axes.stack([c.u_ff for c in commands]))


def _axis_command(axes: Axes, command: Command, i: int) -> Command:
    return Command(axes.column(command.x_r, i), axes.column(command.u_ff, i))


class PerAxisGenerator:
    """x_r (and u_ff) of each axis from that axis's x_d by its own generator."""

    def __init__(self, axes: Axes, generators: list):
        self.axes, self.generators = axes, generators

    def generate(self, t, x_d) -> Command:
        return _joined(self.axes, [g.generate(t, self.axes.column(x_d, i)) for i, g in enumerate(self.generators)])


class PerAxisLearner:
    """A single-axis learner per axis (RBFNN, ILC, the learner FMU); state() keys are AXIS.KEY."""

    def __init__(self, axes: Axes, learners: list):
        self.axes, self.learners = axes, learners

    def start(self, t, x_d, first: Command) -> Command:
        return _joined(self.axes, [lrn.start(t, self.axes.column(x_d, i), _axis_command(self.axes, first, i))
                                   for i, lrn in enumerate(self.learners)])

    def update(self, record: IterationRecord) -> Command:
        ax = self.axes
        return _joined(ax, [lrn.update(IterationRecord(
            record.iteration, record.t, ax.column(record.x_d, i), ax.column(record.x_r, i),
            ax.column(record.u_ff, i), ax.column(record.x, i), record.metrics["axes"][name]))
            for i, (name, lrn) in enumerate(zip(ax.names, self.learners))])

    def convergence(self) -> dict | None:
        """The predicted convergence of model-based learners (learn.convergence's summary): the worst
        axis's, with each axis's figures under "axes"; None for learners without a model (or a prediction)."""
        if not all(hasattr(lrn, "convergence") for lrn in self.learners):
            return None
        each = {name: lrn.convergence() for name, lrn in zip(self.axes.names, self.learners)}
        if any(c is None for c in each.values()):        # an RBFNN or P-type ILC given no model for its prediction
            return None
        worst = min(each.values(), key=lambda c: c["margin"])
        keys = ("max_factor", "at_hz", "margin", "predicted", "q_cutoff_hz", "q_chosen")
        return {**worst, "axes": {name: {k: c[k] for k in keys if k in c} for name, c in each.items()}}

    def state(self) -> dict:
        return {f"{name}.{k}": v for name, lrn in zip(self.axes.names, self.learners) for k, v in lrn.state().items()}

    def close(self) -> None:
        """Close the axes' learners that hold something (a learner FMU, its child process)."""
        for lrn in self.learners:
            if hasattr(lrn, "close"):
                lrn.close()

    def set_state(self, state: dict) -> None:
        for name, lrn in zip(self.axes.names, self.learners):
            prefix = f"{name}."
            lrn.set_state({k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)})



def axis_options(options: dict, axis: str) -> dict:
    """A learner's options for one axis of a scan: the same, but a learner FMU's state_file named per axis
    (learned.state -> learned_x.state, learned_y.state): two learners writing one file would refuse each
    other's state when it is read back."""
    if not options.get("state_file"):
        return dict(options)
    path = Path(options["state_file"])
    return {**options, "state_file": str(path.with_name(f"{path.stem}_{axis}{path.suffix}"))}
