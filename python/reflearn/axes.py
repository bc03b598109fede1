"""The axes of a run and the names of their signals.

A single-axis run (a NURBS or CSV trajectory) has one axis, x, with the signals of the paper:
x_d, x_r, x, x_true [um] and u_ff, d, u [V]. A scan (raster, Lissajous, spiral, 2-D NURBS) has two,
x and y, and every signal is named per axis: x_d, x_r, x, x_true, u_ff_x, d_x, u_x for x and y_d,
y_r, y, y_true, u_ff_y, d_y, u_y for y, the names of the bundled XYStage FMU's variables, so
`[plant.map]` needs no entry for it. Arrays of a multi-axis run are (N, axes) with the columns in
the order of `Axes.names`; a single-axis run keeps its 1-D arrays.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

if TYPE_CHECKING:       # annotations only: this module runs without numpy
    import numpy as np

AXIS_NAMES = ("x", "y")


@dataclass(frozen=True)
class AxisSignals:
    """Our names of one axis's signals."""
    axis: str
    desired: str          # x_d
    reference: str        # x_r
    measured: str         # x
    true: str             # x_true: the noise-free position, for the record only
    feedforward: str      # u_ff [V]
    disturbance: str      # d [V]
    voltage: str          # u [V]


ROLES = tuple(f.name for f in fields(AxisSignals) if f.name != "axis")     # desired, reference, ... voltage


def renaming(source: AxisSignals, target: AxisSignals) -> dict[str, str]:
    """{source's name: target's name} role by role (x_r -> y_r, u_ff -> u_ff_y, ...)."""
    return {getattr(source, r): getattr(target, r) for r in ROLES}


def axis_signals(axis: str, multi: bool) -> AxisSignals:
    tail = f"_{axis}" if multi else ""
    return AxisSignals(axis, f"{axis}_d", f"{axis}_r", axis, f"{axis}_true", f"u_ff{tail}", f"d{tail}", f"u{tail}")


@dataclass(frozen=True)
class Axes:
    names: tuple = ("x",)

    @property
    def multi(self) -> bool:
        return len(self.names) > 1

    @property
    def signals(self) -> tuple[AxisSignals, ...]:
        return tuple(axis_signals(a, self.multi) for a in self.names)

    def inputs(self) -> tuple[str, ...]:
        """Our plant inputs: references, feedforwards, disturbances."""
        return tuple(n for s in self.signals for n in (s.reference, s.feedforward, s.disturbance))

    def outputs(self) -> tuple[str, ...]:
        return tuple(n for s in self.signals for n in (s.measured, s.true, s.voltage))

    def run_outputs(self) -> tuple[str, ...]:
        """What a run reads from the plant each step: the measured and the noise-free positions."""
        return tuple(n for s in self.signals for n in (s.measured, s.true))

    def required(self) -> tuple[str, ...]:
        return tuple(n for s in self.signals for n in (s.reference, s.measured))

    def column(self, a: np.ndarray | None, i: int) -> np.ndarray | None:
        """Axis i's samples of a run array (1-D for a single axis, (N, axes) otherwise)."""
        if a is None:
            return None
        return a if not self.multi else a[:, i]

    def named_columns(self, **arrays) -> dict[str, np.ndarray]:
        """{our signal name: that axis's column} of run arrays given by AxisSignals role, axis by axis:
        named_columns(desired=x_d, reference=x_r) is {x_d, x_r} for one axis, {x_d, x_r, y_d, y_r} for two."""
        return {getattr(s, role): self.column(a, i) for i, s in enumerate(self.signals) for role, a in arrays.items()}

    def stack(self, columns: list) -> np.ndarray | None:
        """The run array from one array per axis (None when every axis has none, zeros for the missing)."""
        if all(c is None for c in columns):
            return None
        import numpy as np      # deferred: the scenario reads axes, and `reflearn --help` the scenario; numpy is ~0.2 s
        if not self.multi:
            return np.asarray(columns[0], float)
        n = len(next(c for c in columns if c is not None))
        return np.column_stack([np.zeros(n) if c is None else c for c in columns])


SINGLE = Axes()
XY = Axes(AXIS_NAMES)


def _all_signal_names() -> tuple[str, ...]:
    """Every name of a signal of ours, for one axis or two (x_d, x_r, ..., y_d, y_r, ..., u_ff_y)."""
    return tuple(dict.fromkeys(getattr(s, r) for axes in (SINGLE, XY) for s in axes.signals for r in ROLES))


# our unit of every signal name: V for a voltage (u_ff, d, u and their per-axis names), um for a position
SIGNAL_UNITS = {n: "V" if n.startswith(("u", "d")) else "um" for n in _all_signal_names()}


def signal_unit(name: str) -> str | None:
    """um for a position, V for a voltage, None for a name that is not ours."""
    return SIGNAL_UNITS.get(name)


def single_axis_name(name: str) -> str:
    """The single-axis name of a per-axis signal (y_r -> x_r, u_ff_y -> u_ff, y -> x): what a single-axis
    part (a learner, a model's channel) calls it; any other name as it is."""
    single = axis_signals("x", False)
    for s in XY.signals:
        name = renaming(s, single).get(name, name)
    return name
