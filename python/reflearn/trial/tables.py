"""A reference as the files a stage controller takes, written atomically.

For one reference (the learner's x_r [um] on the trajectory's sample grid) the wave-generator
table is: `lead_in` samples at the first value (time to trigger the recorder), the reference,
`lead_out` samples at the last value. It is written three ways, in the scenario's table unit:

- STEM.txt: one value per line, rounded to the table resolution: what a wave generator uploads;
- STEM.csv: columns `time [s]` and `x_r [UNIT]` (time from the table's first sample);
- STEM.mat: `time`, `x_r` (column vectors), `reference` = [time x_r], `Ts`, `unit`,
  `lead_in_samples`, `lead_out_samples`, `x_r_um` (the same table in um).

The reference the learner is told it played is the one read back from STEM.txt's text,
so that what is learnt from is exactly what the stage was given.

A scan (several axes, one wave generator per axis) has one table per axis, STEM_AXIS.{txt,csv,mat}
(reference_001_x.txt, reference_001_y.txt), each as above with the axis's set point (x_r, y_r) in
place of x_r; Table.values is then (N, axes).
"""
from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..axes import SINGLE, Axes
from ..results import atomic_write_bytes, atomic_write_text
from ..scenario import LENGTH_UNITS, TrialSpec

SUFFIXES = (".txt", ".csv", ".mat")


@dataclass
class Table:
    """A wave-generator table: values in um, the reference's part of it, the lead samples."""
    values: np.ndarray          # um, the whole table as the stage plays it ((N, axes) for several axes)
    lead_in: int
    lead_out: int
    sample_time: float

    @property
    def core(self) -> np.ndarray:
        return self.values[self.lead_in:len(self.values) - self.lead_out]

    def core_times(self) -> np.ndarray:
        """Table times [s] of the reference's samples."""
        return (self.lead_in + np.arange(len(self.core))) * self.sample_time


def um_per_unit(trial: TrialSpec) -> float:
    return trial.table_um_per_volt if trial.table_unit == "V" else LENGTH_UNITS[trial.table_unit]


def _format(values: np.ndarray, resolution: float) -> list[str]:
    if resolution <= 0:
        return [repr(float(v)) for v in values]
    decimals = max(0, int(math.ceil(-math.log10(resolution) - 1e-9)))
    q = np.round(values / resolution) * resolution
    return [f"{v:.{decimals}f}" for v in q]


def with_leads(core: np.ndarray, lead_in: int, lead_out: int) -> np.ndarray:
    """The whole table of a reference (N,) or (N, axes): at its first value lead_in samples before, at its last
    lead_out samples after."""
    return np.concatenate([np.repeat(core[:1], lead_in, axis=0), core, np.repeat(core[-1:], lead_out, axis=0)])


def played_cycles(trial: TrialSpec) -> int:
    """How many times the stage plays a trial's table back to back: 1, or a cyclic trial's settling and
    averaged cycles."""
    return trial.settle_cycles + trial.cycles


def as_played(core: np.ndarray, lead_in: int, lead_out: int, sample_time: float, cycles: int = 1) -> Table:
    """The table as the stage plays it: the reference's samples `core` ((N,) or (N, axes)) `cycles` times back
    to back, with the leads (none in a cyclic trial)."""
    reps = (cycles,) + (1,) * (np.ndim(core) - 1)
    return Table(with_leads(np.tile(core, reps), lead_in, lead_out), lead_in, lead_out, sample_time)


def make_table(x_r: np.ndarray, trial: TrialSpec) -> tuple[Table, list]:
    """The table of reference x_r [um] (already within the stage's limits): its values in um
    as the stage will read them, and their text in the table unit (for (N, axes): a list per axis)."""
    ts = trial.sample_time
    lead_in, lead_out = int(round(trial.lead_in / ts)), int(round(trial.lead_out / ts))
    full = with_leads(np.asarray(x_r, float), lead_in, lead_out)
    f = um_per_unit(trial)
    res = trial.table_resolution
    lo, hi = trial.limits.stroke
    scaled = full / f
    if res > 0:   # rounding must not step outside the stroke
        scaled = np.clip(scaled, math.ceil(lo / f / res - 1e-9) * res, math.floor(hi / f / res + 1e-9) * res)
    if scaled.ndim == 1:
        text = _format(scaled, res)
        values = np.array([float(s) for s in text]) * f
    else:
        text = [_format(scaled[:, i], res) for i in range(scaled.shape[1])]
        values = np.column_stack([[float(s) for s in col] for col in text]) * f
    return Table(values, lead_in, lead_out, ts), text


def stems(stem: str, axes: Axes = SINGLE) -> list[str]:
    """The tables' stems of a reference: STEM for one axis, STEM_AXIS for each of several."""
    return [stem] if not axes.multi else [f"{stem}_{a}" for a in axes.names]


def write(folder: Path, stem: str, table: Table, text: list, trial: TrialSpec, info: dict,
          axes: Axes = SINGLE) -> list[Path]:
    """STEM.txt, STEM.csv and STEM.mat in folder (for several axes those of each axis, STEM_AXIS.*, axis
    by axis); returns their paths, the .txt of each axis first."""
    if axes.multi:
        files = [_write(folder, st, Table(table.values[:, i], table.lead_in, table.lead_out, table.sample_time),
                        text[i], trial, {**info, "axis": s.axis}, s.reference)
                 for i, (st, s) in enumerate(zip(stems(stem, axes), axes.signals))]
        return [f[0] for f in files] + [p for f in files for p in f[1:]]
    return _write(folder, stem, table, text, trial, info, "x_r")


def _write(folder: Path, stem: str, table: Table, text: list[str], trial: TrialSpec, info: dict,
           signal: str) -> list[Path]:
    from scipy.io import savemat
    unit = trial.table_unit
    ts = table.sample_time
    t = np.arange(len(text)) * ts
    folder = Path(folder)
    paths = [folder / f"{stem}{s}" for s in SUFFIXES]
    atomic_write_text(paths[0], "\n".join(text) + "\n")
    atomic_write_text(paths[1], f"time [s],{signal} [{unit}]\n" + "".join(f"{tk:.9g},{v}\n" for tk, v in zip(t, text)))
    col = lambda a: np.asarray(a, float).reshape(-1, 1)  # noqa: E731
    x_unit = np.array([float(s) for s in text])
    buf = io.BytesIO()
    savemat(buf, {"time": col(t), signal: col(x_unit), "reference": np.column_stack([t, x_unit]), "Ts": float(ts),
                  "unit": unit, "lead_in_samples": table.lead_in, "lead_out_samples": table.lead_out,
                  f"{signal}_um": col(table.values), "info": {k: v for k, v in info.items() if v is not None}},
            do_compression=True, oned_as="column")
    atomic_write_bytes(paths[2], buf.getvalue())
    return paths
