"""Continuous operation: a method's iterations as one run of the plant, never reset, as on a real stage.

The stage's state (hysteresis, creep, the controller's integrator, the sensor-noise stream) carries from
one iteration to the next. Between iterations the reference moves from the last value played back to the
first along a minimum-jerk path of `return_time` (played, not scored: the learner FMU's `gap`); with
return_time = 0 the next iteration follows at once, so a periodic task's periods run back to back.
An iteration may play its command several times (`cycles`, after `settle_cycles`), as a wave generator
plays a table cycle after cycle: the learner then sees the mean of those cycles.

A run resumed after a kill continues the plant from the FMU state its checkpoint holds (the master's, where
the FMU declares canGetAndSetFMUstate and canSerializeFMUstate); for an FMU that cannot serialize its state it
plays the iterations already written again, from their files, on a fresh instance (the replay: one plant run
per iteration done).
"""
from __future__ import annotations

import sys

import numpy as np

from .axes import Axes
from .roles import Command, Plant
from .signals import minimum_jerk_shape


def minimum_jerk(start, end, samples: int) -> np.ndarray:
    """`samples` points from start towards end (both excluded: the next sample plays end), along
    signals.minimum_jerk_shape; start and end are numbers or one row per axis."""
    shape = minimum_jerk_shape(np.arange(1, samples + 1) / (samples + 1))
    start, end = np.asarray(start, float), np.asarray(end, float)
    return start + (end - start) * (shape if start.ndim == 0 else shape[:, None])


def return_move(previous: Command, samples: int) -> Command:
    """What is played between two iterations: x_r from previous's last value back to its first, u_ff held at
    its first (the learner FMU's gap: the update may still be running, the new first value is not known)."""
    x_r = minimum_jerk(previous.x_r[-1], previous.x_r[0], samples)
    u_ff = None if previous.u_ff is None else np.repeat(previous.u_ff[:1], samples, axis=0)
    return Command(x_r, u_ff)


def return_samples(return_time: float, step: float) -> int:
    """run.return_time in samples of `step`; ValueError unless it is 0 or a whole number of samples (at least one)."""
    n = round(return_time / step)
    if return_time and (n < 1 or abs(n * step - return_time) > 1e-9 * max(return_time, step)):
        raise ValueError(f"{return_time:g} s is not a whole number of the plant's {step:g} s steps")
    return n


def task_join_error(x_d: np.ndarray, return_samples: int) -> str | None:
    """Why a task cannot be repeated back to back with no return move (its end is not next to its start:
    the reference would jump), or None."""
    if return_samples or len(x_d) < 2:
        return None
    jump = np.max(np.abs(np.asarray(x_d[0], float) - x_d[-1]))
    step = np.max(np.abs(np.diff(x_d, axis=0)))
    if jump <= 2 * step + 1e-9:
        return None
    return (f"the task ends at {np.ravel(x_d[-1])[0]:.6g} um and starts at {np.ravel(x_d[0])[0]:.6g} um: repeated "
            f"with no return move, the reference would jump by {jump:.4g} um (its largest step within the task is "
            f"{step:.3g} um); give run.return_time [s] for the move back")


def tell_back_to_back(learner, return_samples: int, cycles: int = 1, settle_cycles: int = 0) -> None:
    """Tell a model-based learner (learn.correction's back_to_back) that its trials are played back to back,
    `return_samples` apart: each starts where the last left the stage, and of the cycles averaged only the first
    lacks the change carried in from the trial before (none of them after a settling cycle). Others: nothing."""
    if hasattr(learner, "back_to_back"):
        learner.back_to_back = return_samples
        learner.carried_share = 0.0 if settle_cycles else 1.0 / cycles


class Stream:
    """A method's iterations on one plant instance: the first starts it, each later one continues it after the
    return move. play() returns the plant's outputs over the iteration's samples only."""

    def __init__(self, plant: Plant, axes: Axes, return_samples: int, cycles: int = 1, settle_cycles: int = 0):
        self.plant, self.axes, self.return_samples = plant, axes, return_samples
        self.cycles, self.settle_cycles = cycles, settle_cycles
        self.previous: Command | None = None
        self.feeds = False      # u_ff was played: it is set from then on (a running FMU holds the last value)

    def _inputs(self, *commands: Command) -> dict[str, np.ndarray]:
        x_r = np.concatenate([c.x_r for c in commands])
        self.feeds = self.feeds or any(c.u_ff is not None for c in commands)
        if not self.feeds:
            return self.axes.named_columns(reference=x_r)
        u_ff = np.concatenate([np.zeros_like(c.x_r) if c.u_ff is None else c.u_ff for c in commands])
        return self.axes.named_columns(reference=x_r, feedforward=u_ff)

    def play(self, command: Command, overrides: dict | None = None) -> dict[str, np.ndarray]:
        """One iteration; overrides (a noise seed) apply to the first only: a running FMU takes no parameters."""
        if self.previous is None:
            out = self.plant.simulate(self._inputs(command), overrides=overrides, mode="start")
        else:
            g = self.return_samples
            played = (return_move(self.previous, g), command) if g else (command,)
            out = {k: v[g:] for k, v in self.plant.simulate(self._inputs(*played), mode="continue").items()}
        self.previous = command
        return out

    def iteration(self, command: Command, overrides: dict | None = None) -> tuple[dict, dict]:
        """The command played settle_cycles + cycles times: (the last cycle's outputs, the mean of the cycles
        after the settling ones)."""
        outs = [self.play(command, overrides) for _ in range(self.settle_cycles + self.cycles)]
        kept = outs[self.settle_cycles:]
        return outs[-1], kept[0] if len(kept) == 1 else {k: np.mean([o[k] for o in kept], axis=0) for k in kept[0]}

    def _command_of(self, sig: dict) -> Command:
        """The command an iteration file holds (its u_ff only where it is not all zero)."""
        x_r = self.axes.stack([sig[s.reference] for s in self.axes.signals])
        u_ff = self.axes.stack([sig.get(s.feedforward) for s in self.axes.signals])
        return Command(x_r, None if u_ff is None or not np.any(u_ff) else u_ff)

    def resume_after(self, sig: dict) -> None:
        """Continue after the iteration whose file is `sig`, the plant's state already set (FMU state)."""
        self.previous = self._command_of(sig)
        self.feeds = self.previous.u_ff is not None

    def replay(self, iterations: list[dict], overrides: dict | None, quiet: bool) -> None:
        """Play the written iterations (their x_r, u_ff and x columns) again on a fresh instance, and say
        how far the measured x differs from what was recorded (0 for a deterministic plant)."""
        worst = 0.0
        for i, sig in enumerate(iterations):
            out = self.iteration(self._command_of(sig), overrides if i == 0 else None)[1]
            for s in self.axes.signals:
                worst = max(worst, float(np.max(np.abs(out[s.measured] - sig[s.measured]))))
        if not quiet:
            print(f"  replayed {len(iterations)} iteration(s) to bring the plant back to its state (continuous "
                  f"run): measured position within {worst:.3g} um of the recorded", file=sys.stderr)
