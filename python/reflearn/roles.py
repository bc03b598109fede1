"""The roles the master connects, one protocol each, and the data that passes between them.

- A *plant* (Plant) is described by its FMU's interface and steps whole sequences:
  reflearn.fmi.component.FmuComponent in this process, reflearn.fmi.isolation.IsolatedFmu in a
  child process; both are an fmi.component.FmuInterface plus `simulate` and `close`.
- A *generator* turns the desired trajectory x_d into the first Command (x_r, u_ff) at
  once: identity, the offline DNN, or a generator FMU stepped through x_d.
- A *learner* starts from that Command and returns the next one after each iteration
  (RBFNN, ILC), or keeps it (NoLearner).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np


@dataclass
class Command:
    """What the plant is given for one iteration: reference x_r [um], feedforward u_ff [V]."""
    x_r: np.ndarray
    u_ff: np.ndarray | None = None


@dataclass
class IterationRecord:
    """One finished iteration, as the learner sees it (all arrays of the same length)."""
    iteration: int
    t: np.ndarray
    x_d: np.ndarray
    x_r: np.ndarray
    u_ff: np.ndarray | None
    x: np.ndarray
    metrics: dict


class LearningStopped(Exception):
    """A learner gave up (divergence, NaN): the message says why; the master keeps the best."""


class LearnerFailed(Exception):
    """A learner's own code failed (its FMU crashed, hung, exited or returned an error): the method fails, the
    best reference so far kept; the message says what happened."""


class Plant(Protocol):
    """What the master, the DNN's data collection and the tools use of a plant."""
    path: Path                       # the FMU file
    md: object                       # its fmpy ModelDescription
    step: float                      # [s] one sample: one FMU step
    variables: dict                  # FMU variable name -> fmpy ModelVariable
    parameters: dict                 # FMU variable name -> value set before every run
    inputs: dict                     # our signal name (x_r, u_ff, d) -> fmi.component.Mapped
    outputs: dict                    # our signal name (x, ...) -> fmi.component.Mapped

    def range_violation(self, inputs: dict[str, np.ndarray]) -> str | None: ...

    def simulate(self, inputs: dict[str, np.ndarray], n: int | None = None,
                 overrides: dict | None = None, mode: str = "reset") -> dict[str, np.ndarray]: ...
    # mode: "reset" (the paper's protocol), "start" or "continue" (one stream: fmi.component.FmuComponent)

    def close(self) -> None: ...


class Generator(Protocol):
    def generate(self, t: np.ndarray, x_d: np.ndarray) -> Command: ...


class Learner(Protocol):
    """start and update return a new Command each time (never one changed in place later); state()
    is a snapshot that nothing the learner does afterwards changes: the master writes both on a
    background thread without copying them again."""

    def start(self, t: np.ndarray, x_d: np.ndarray, first: Command) -> Command: ...

    def update(self, record: IterationRecord) -> Command: ...

    def state(self) -> dict: ...          # arrays and JSON-able values, for checkpoints

    def set_state(self, state: dict) -> None: ...


class IdentityGenerator:
    """x_r = x_d: the stage's own controller alone (the PID row of Table 3)."""

    def generate(self, t, x_d):
        return Command(x_r=np.array(x_d, dtype=float))


class NoLearner:
    """Keeps the generator's command for every iteration."""

    def start(self, t, x_d, first):
        return first

    def update(self, record):
        return Command(record.x_r, record.u_ff)

    def state(self) -> dict:
        return {}

    def set_state(self, state: dict) -> None:
        pass


class FmuGenerator:
    """A generator FMU (input x_d, output x_r) stepped through the whole x_d at once.

    An FMU whose x_r lags x_d (a look-ahead made causal) declares the lag as a parameter
    `delay_samples`; x_d is then held at its last value for that many extra samples and the
    output shifted back, so x_r lines up with x_d."""

    def __init__(self, component):
        self.component = component
        var = component.variables.get("delay_samples")
        self.delay = int(var.start) if var is not None and var.start is not None else 0

    def generate(self, t, x_d):
        x_d = np.asarray(x_d, float)
        padded = np.concatenate([x_d, np.repeat(x_d[-1:], self.delay)])
        try:
            x_r = self.component.simulate({"x_d": padded})["x_r"]
        finally:
            self.component.close()      # an isolated generator's child and extraction go now
        return Command(x_r=x_r[self.delay:self.delay + len(x_d)])
