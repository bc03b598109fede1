"""One recorded trial: read as data, converted to our units, checked, aligned to its reference.

A recording is a CSV (or other delimited text) file or a MATLAB .mat file from a stage's data
recorder. The scenario's [trial.recording] names its columns (or .mat variables) and their
units: `x` the measured position (required), `x_r` the set point as the controller saw it,
`u` the amplifier voltage, `time` (or `sample_time` when there is no time column); a scan's axis y
adds `y` (required), `y_r` and `u_y` (scenario.recorded_axes).

Reading: text is parsed line by line (header lines before the column names are skipped, the
delimiter is found from the header line), .mat files with scipy.io.loadmat; nothing is
evaluated or unpickled. Every refusal is one RecordingError line naming the file and the column.

Alignment (`align`): the recorder and the wave generator are started by separate triggers, so
the recording may start before or after the table. The offset is the lag, in recording
samples, at which the recording best matches the table sampled on the recording's grid
(least squares over the overlap: the cross-correlation normalised by the overlapping energy,
computed for every lag by FFT) of the recorded set point (`x_r`): the match is exact. The
position alone cannot tell the trigger offset from the closed loop's lag (x lags x_r), and a
learner fed a recording shifted by that lag learns a reference that makes the stage lead by it
while the measured e_rms falls: so a scenario without a recorded set point gives the known
offset (trial.recording.offset, e.g. 0 where the wave generator triggers the recorder).
A scan's recorder channels share one trigger: its one offset is the lag that best matches the
set points of all axes together (the sum of their mismatches).
Offsets are whole recording samples: a recorder and a wave generator on one controller run on
one clock. The recording is then resampled (linear interpolation) at the reference's sample
instants.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..axes import SINGLE, Axes
from ..scenario import RecordingSpec, recorded_axes

# The largest recording read: a 618 MB CSV of 10^7 rows took 5.1 GB to parse; 200 MB is 3 million rows of four
# columns, ten E-727 data recorder lengths
MAX_RECORDING_BYTES = 200 * 1024 ** 2
SIGNAL_ORDER = ("time", "x", "x_r", "u", "y", "y_r", "u_y")


class RecordingError(ValueError):
    """A recording refused: one line naming the file and, where one is at fault, the column."""

    def __init__(self, file, column: str | None, message: str):
        self.file, self.column = str(file), column
        super().__init__(f"{file}: column {column!r}: {message}" if column else f"{file}: {message}")


@dataclass
class Recording:
    """A recording in our units: x, x_r [um], u [V], time [s]; sample_time [s]."""
    path: Path
    signals: dict[str, np.ndarray]
    columns: dict[str, str]                 # our signal -> its column (variable) name in the file
    sample_time: float
    sha256: str
    locate: list = field(default_factory=list)   # sample index -> "line N" / "sample N" for messages
    units: dict = field(default_factory=dict)    # our signal -> (the file's unit, its factor to ours)

    def where(self, i: int) -> str:
        return self.locate[i] if i < len(self.locate) else f"sample {i + 1}"

    def error(self, signal: str | None, message: str) -> RecordingError:
        return RecordingError(self.path, self.columns.get(signal) if signal else None, message)

    def __len__(self):
        return len(self.signals["x"])


# ---------------- reading ----------------

def read(path: str | Path, spec: RecordingSpec) -> Recording:
    """Read a recording as data (CSV / text or .mat) with the columns and units of `spec`
    (a resolved [trial.recording]); checks NaN, Inf, empty cells and the time column."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(path, None, "no such file")
    size = path.stat().st_size
    if size > MAX_RECORDING_BYTES:
        raise RecordingError(path, None, f"{size} bytes, more than the {MAX_RECORDING_BYTES} a recording may have "
                             "(its parsing takes several times that in memory: record fewer points or columns)")
    raw = path.read_bytes()
    wanted = {sig: spec.columns[sig] for sig in SIGNAL_ORDER if sig in spec.columns}
    if raw[:128].lstrip().startswith(b"MATLAB") or path.suffix.lower() == ".mat":
        values, locate = _read_mat(path, wanted)
    else:
        values, locate = _read_text(path, raw, wanted)
    rec = Recording(path, {}, {sig: e.name for sig, e in wanted.items()}, 0.0,
                    hashlib.sha256(raw).hexdigest(), locate, {sig: (e.unit, e.scale) for sig, e in wanted.items()})
    n = None
    for sig, v in values.items():
        bad = ~np.isfinite(v)
        if bad.any():
            i = int(np.argmax(bad))
            raise rec.error(sig, f"{'NaN' if math.isnan(v[i]) else 'Inf'} at {rec.where(i)}")
        if n is not None and len(v) != n:
            raise rec.error(sig, f"{len(v)} samples, but {rec.columns['x']!r} has {n}")
        n = len(v)
        rec.signals[sig] = v * wanted[sig].scale
    if n is None or n < 3:
        raise rec.error("x", f"{n or 0} samples: not a recording")
    if "time" in rec.signals:
        rec.sample_time = _check_time(rec)
    else:
        rec.sample_time = float(spec.sample_time)
    return rec


def _split(line: str, delimiter):
    return [c.strip().strip('"').strip("'") for c in (line.split(delimiter) if delimiter else line.split())]


def _read_text(path: Path, raw: bytes, wanted: dict) -> tuple[dict, list]:
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    lines = text.splitlines()
    names = [e.name for e in wanted.values()]
    header, delimiter = None, None
    for i, line in enumerate(lines[:200]):
        for d in (",", ";", "\t", None):
            cells = _split(line.lstrip("#").strip(), d)
            if all(n in cells for n in names):
                header, delimiter, index = i, d, {n: cells.index(n) for n in names}
                break
        if header is not None:
            break
    if header is None:
        missing = [n for n in names if not any(n in line for line in lines[:200])]
        column = missing[0] if missing else names[0]
        raise RecordingError(path, column, "not found in any header line of the first 200 lines"
                             + (f" (columns of the file: {lines[0][:120]!r})" if lines else " (the file is empty)"))
    cols = {sig: [] for sig in wanted}
    locate = []
    for lineno, line in enumerate(lines[header + 1:], header + 2):
        s = line.strip()
        if s.startswith("#") or (not s and all(not rest.strip() for rest in lines[lineno - 1:])):
            continue
        cells = _split(s, delimiter) if s else []
        for sig, e in wanted.items():
            j = index[e.name]
            cell = cells[j] if j < len(cells) else ""
            if not cell:
                raise RecordingError(path, e.name, f"no value at line {lineno}: a gap in the recording")
            try:
                cols[sig].append(float(cell))
            except ValueError:
                raise RecordingError(path, e.name, f"{cell[:40]!r} at line {lineno} is not a number") from None
        locate.append(f"line {lineno}")
    return {sig: np.asarray(v, float) for sig, v in cols.items()}, locate


def _read_mat(path: Path, wanted: dict) -> tuple[dict, list]:
    from scipy.io import loadmat
    try:
        data = loadmat(path, squeeze_me=True, struct_as_record=False)
    except NotImplementedError:
        raise RecordingError(path, None, "a MATLAB v7.3 (HDF5) file: save it with -v7 (or -v6)") from None
    except Exception as e:      # noqa: BLE001 - scipy's reader of untrusted bytes raises whatever it met
        # (MatReadError, ValueError, IndexError, KeyError, zlib.error, EOFError, ... on a damaged file)
        raise RecordingError(path, None, f"not a readable .mat file ({str(e).splitlines()[0] if str(e) else e!r})") \
            from None
    out = {}
    for sig, e in wanted.items():
        if e.name not in data:
            found = ", ".join(k for k in data if not k.startswith("__")) or "none"
            raise RecordingError(path, e.name, f"no such variable (variables: {found})")
        v = data[e.name]
        if not isinstance(v, np.ndarray) or v.dtype.kind not in "fiub" or (v.ndim > 1 and min(v.shape) > 1):
            raise RecordingError(path, e.name, "not a numeric vector")
        out[sig] = np.asarray(v, float).ravel()
    n = max(len(v) for v in out.values())
    return out, [f"sample {i + 1}" for i in range(n)]


def _check_time(rec: Recording) -> float:
    t = rec.signals["time"]
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0)) + 1
        raise rec.error("time", f"does not increase at {rec.where(i)}")
    h = float(np.median(dt))
    big = dt > 1.5 * h
    if big.any():
        i = int(np.argmax(big))
        raise rec.error("time", f"a gap of {dt[i] * 1e3:.4g} ms after {rec.where(i)} "
                        f"(sample time {h * 1e3:.4g} ms): samples are missing")
    return h


# ---------------- aligning ----------------

@dataclass
class Alignment:
    """Where the table's first sample lies in the recording: offset [s] = the table time of the
    recording's first sample (positive: the recorder started after the wave generator)."""
    lag: int                   # recording samples
    offset: float              # s
    channel: str               # "x_r" (matched; "x_r,y_r" for the set points of two axes), or "fixed"
    residual_rms: float        # um, of the matched channels at that lag (rms over them)

    @property
    def channels(self) -> list[str]:
        return [] if self.channel == "fixed" else self.channel.split(",")


def ratio(table_step: float, rec_step: float) -> float:
    """table_step / rec_step, snapped to a whole number (or its inverse) when it is one."""
    r = table_step / rec_step
    for cand in (round(r), 1 / max(round(1 / r), 1)):
        if cand and abs(r / cand - 1) < 1e-6:
            return float(cand)
    return r


def on_recording_grid(table: np.ndarray, table_step: float, rec_step: float) -> np.ndarray:
    """The table as a sample-and-hold signal, sampled on the recording's grid from the table's start."""
    r = ratio(table_step, rec_step)
    n = int(math.floor((len(table) - 1) * r + 1e-9)) + 1
    idx = np.minimum(np.floor(np.arange(n) / r + 1e-9).astype(int), len(table) - 1)
    return table[idx]


def mismatch(expected: np.ndarray, recorded: np.ndarray, min_overlap: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean squared difference of recorded(i) and expected(i + lag) over their overlap, for every
    lag whose overlap has at least min_overlap samples: (lags, msd)."""
    from scipy import signal
    mean = float(np.mean(expected))
    e, r = expected - mean, recorded - mean
    L, M = len(e), len(r)
    cross = signal.correlate(e, r, mode="full", method="fft")
    lags = signal.correlation_lags(L, M, "full")
    lo = np.maximum(0, -lags)                      # valid i: lo <= i < hi
    hi = np.minimum(M, L - lags)
    count = hi - lo
    cr = np.concatenate([[0.0], np.cumsum(r ** 2)])
    ce = np.concatenate([[0.0], np.cumsum(e ** 2)])
    keep = count >= min_overlap
    lags, lo, hi, count, cross = lags[keep], lo[keep], hi[keep], count[keep], cross[keep]
    msd = (cr[hi] - cr[lo] + ce[hi + lags] - ce[lo + lags] - 2 * cross) / count
    return lags, np.maximum(msd, 0.0)


def align(rec: Recording, table: np.ndarray, table_step: float, window: float,
          fixed: float | None = None, axes: Axes = SINGLE) -> Alignment:
    """Estimate the trigger offset of `rec` against the played `table` [um] ((N, axes) for several
    axes) from its recorded set points (of every axis that has one), refusing one beyond +-window [s];
    `fixed`: a known offset [s] instead."""
    if fixed is not None:
        return Alignment(int(round(fixed / rec.sample_time)), float(fixed), "fixed", float("nan"))
    used = [(i, r.reference) for i, r in enumerate(recorded_axes(axes)) if r.reference in rec.signals]
    channel = used[0][1]
    lags, msd = None, 0.0
    for i, sig in used:
        expected = on_recording_grid(axes.column(table, i), table_step, rec.sample_time)
        recorded = rec.signals[sig]
        lags, m = mismatch(expected, recorded, max(3, min(len(expected), len(recorded)) // 2))
        if not len(lags):
            raise rec.error(sig, f"{len(recorded)} samples {rec.sample_time:.4g} s apart against a table of "
                            f"{len(table)} samples {table_step:g} s apart: too few on each other's grid to align "
                            "(check the time column's unit, or trial.recording.sample_time)")
        msd = msd + m / len(used)
    # the least mismatch, and of equal ones the smallest offset: a table played back to back (a cyclic trial) matches
    # its recording as well one period later (1e-9 of the largest mismatch: the FFT's rounding)
    near = np.flatnonzero(msd <= msd.min() + 1e-9 * max(float(msd.max()), 1e-30))
    best = int(near[np.argmin(np.abs(lags[near]))])
    lag = int(lags[best])
    offset, rms = lag * rec.sample_time, float(math.sqrt(msd[best]))
    r = ratio(table_step, rec.sample_time)
    if not (r >= 1 and r == round(r)):     # a recording slower than the table, or not by a whole multiple
        offset, rms = _refined_offset(rec, table, table_step, used, axes, offset)
        lag = int(round(offset / rec.sample_time))
    if abs(offset) > window + 0.5 * rec.sample_time:
        raise rec.error(channel, f"trigger offset {offset * 1e3:+.4g} ms ({lag:+d} recording samples) is beyond the "
                        f"window of +-{window * 1e3:g} ms (trial.trigger_window): check the recorder's trigger, "
                        "or that this is the recording of this reference")
    return Alignment(lag, offset, ",".join(sig for _, sig in used), rms)


REFINE_STEPS = 200      # sub-sample trigger offsets tried, over two recording samples


def _refined_offset(rec, table, table_step: float, used, axes, coarse: float) -> tuple[float, float]:
    """(offset [s], rms mismatch [um]) of a recording whose rate is not a whole multiple of the table's, to a
    hundredth of a recording sample around the whole-sample `coarse` one: the recorder's and the
    wave generator's dividers are independent, so the trigger falls between recording samples, and the held
    table's steps land on other recording samples at each sub-sample offset (at the whole-sample one, a set
    point changing by a table step between samples mismatched by that step, and was refused as another trial's).
    Every offset of an interval gives the same recorded set point: the middle of the one nearest `coarse`."""
    i = np.arange(len(rec))
    deltas = coarse + rec.sample_time * np.linspace(-1.0, 1.0, REFINE_STEPS + 1)
    msd = np.full(len(deltas), np.inf)
    for n, delta in enumerate(deltas):
        idx = np.floor((i * rec.sample_time + delta) / table_step + 1e-9).astype(int)
        ok = (idx >= 0) & (idx < len(table))
        if ok.sum() >= max(3, len(rec) // 2):
            msd[n] = sum(float(np.mean((axes.column(table, k)[idx[ok]] - rec.signals[sig][ok]) ** 2))
                         for k, sig in used) / len(used)
    tied = np.flatnonzero(msd <= msd.min() + 1e-12)
    at = tied[np.argmin(np.abs(deltas[tied] - coarse))]
    lo = hi = at
    while lo - 1 in tied:
        lo -= 1
    while hi + 1 in tied:
        hi += 1
    return float((deltas[lo] + deltas[hi]) / 2), float(math.sqrt(msd[at]))


def resample(rec: Recording, alignment: Alignment, times: np.ndarray) -> dict[str, np.ndarray]:
    """The recording's signals at table times `times` [s] (linear interpolation); refuses a
    recording that does not cover them."""
    f = (np.asarray(times) - alignment.offset) / rec.sample_time
    n = len(rec)
    if f[0] < -1e-6 or f[-1] > n - 1 + 1e-6:
        covered = (alignment.offset, alignment.offset + (n - 1) * rec.sample_time)
        raise rec.error("x", f"shorter than the reference: it covers table times {covered[0] * 1e3:.4g} to "
                        f"{covered[1] * 1e3:.4g} ms (trigger offset {alignment.offset * 1e3:+.4g} ms), the reference "
                        f"needs {times[0] * 1e3:.4g} to {times[-1] * 1e3:.4g} ms")
    f = np.clip(f, 0, n - 1)
    grid = np.arange(n)
    return {sig: np.interp(f, grid, v) for sig, v in rec.signals.items() if sig != "time"}


def check_length(rec: Recording, duration: float) -> None:
    """Refuse a recording whose span is shorter than the reference's `duration` [s]."""
    span = (len(rec) - 1) * rec.sample_time
    if span < duration - 1e-9:
        raise rec.error("x", f"shorter than the reference: {len(rec)} samples at {1 / rec.sample_time:g} Hz "
                        f"({span:.6g} s) for a reference of {duration:.6g} s")


def check_saturation(rec: Recording, alignment: Alignment, table: np.ndarray, table_step: float,
                     saturation_time: float, axes: Axes = SINGLE) -> None:
    """Refuse a recorded position or voltage (x, u; per axis for several: y, u_y) that sits exactly at its
    own maximum or minimum for saturation_time [s] or longer while its axis's reference moves: a clipped
    sensor or amplifier."""
    if saturation_time <= 0:
        return
    for i, r in enumerate(recorded_axes(axes)):
        _check_saturation(rec, alignment, axes.column(table, i), table_step, saturation_time, (r.measured, r.voltage))


def _check_saturation(rec, alignment, table, table_step, saturation_time, signals) -> None:
    need = max(3, int(math.ceil(saturation_time / rec.sample_time)))
    expected = on_recording_grid(table, table_step, rec.sample_time)
    span = float(np.ptp(table)) or 1.0
    for sig in signals:
        v = rec.signals.get(sig)
        if v is None:
            continue
        for which, level in (("maximum", v.max()), ("minimum", v.min())):
            start, length = _longest_run(v == level)
            if length < need:
                continue
            j0, j1 = start + alignment.lag, start + length + alignment.lag
            moving = j1 > 0 and j0 < len(expected) and np.ptp(expected[max(j0, 0):min(j1, len(expected))]) > 1e-3 * span
            if moving:
                unit = rec.units[sig]
                raise rec.error(sig, f"flat at {level / unit[1]:.6g} {unit[0]} (its {which}) for {length} samples "
                                f"({length * rec.sample_time * 1e3:.4g} ms) from {rec.where(start)} while the reference "
                                "moves: the sensor or the amplifier saturated")


def _longest_run(mask: np.ndarray) -> tuple[int, int]:
    if not mask.any():
        return 0, 0
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    k = int(np.argmax(ends - starts))
    return int(starts[k]), int(ends[k] - starts[k])


def data_digest(signals: dict[str, np.ndarray]) -> str:
    """sha256 of resampled signals: the same data in another file format has the same digest."""
    h = hashlib.sha256()
    for k in sorted(signals):
        h.update(k.encode())
        h.update(np.round(np.asarray(signals[k], float), 9).tobytes())
    return h.hexdigest()


def write_recording(path: Path, spec: RecordingSpec, signals: dict[str, np.ndarray]) -> None:
    """What a device hands back: `signals` (our names and units) as a CSV with [trial.recording]'s column names,
    in their units, written atomically (a kill leaves none)."""
    from ..results import atomic_write_text
    columns = spec.columns
    names = [sig for sig in SIGNAL_ORDER if sig in columns]
    rows = np.column_stack([signals[sig] / columns[sig].scale for sig in names])
    atomic_write_text(path, ",".join(columns[sig].name for sig in names) + "\n" +
                      "\n".join(",".join(f"{v:.12g}" for v in row) for row in rows) + "\n")
