"""A method started from a reference learnt on another task (generator = "reference"): what a learner
converged to on a task, carried to the same waveform at another amplitude, offset or rate.

    generator = "reference"
    generator_options = { source = "results/sine100", method = "Combined" }    # or source = "learnt.csv"

The source is a finished run folder (its method's kept reference, reflearn.run_folder; `method` and
`iteration` as `reflearn export` takes them), a CSV with the columns time, x_d and x_r, or a reference-player
FMU (its table, read from the checked archive), each at the plant's sample time and learnt on the same stage.

How it carries (map, then add): the new task x_d is matched to the source's as

    x_d(t) = a x_d,src(t0,src + r (t - t0)) + b

where t0 and t0,src are where each starts to move and r the ratio of their moving times (of a periodic
task of reflearn.waves, the wave itself: its approach moves from and to rest are left out); a and b are
the least-squares fit over that span, and a task that this leaves more than FIT_TOLERANCE of its
peak-to-peak away from is refused (another waveform: the message says how far). The reference is then

    x_r = L(x_d) + a R(t0,src + r (t - t0)),    R = x_r,src - L(x_d,src)

L the plant's identified linear loop inverted with preview (ident.inverse, as generator =
"linear_inverse"): the linear dynamics are inverted for the new task exactly, at any rate, and what the
learner found beyond them (hysteresis, the model's error) is carried by the task's phase, scaled by its
amplitude (before the source's first sample and after its last, R holds those). At the same rate and with
the same approach this is a x_r,src + b: the learnt reference scaled and shifted.

generator = "dnn_reference" carries over the offline DNN instead: L is the DNN (trained as generator = "dnn"
trains it, with the same generator_options: family, from_runs), so R is what the learner found beyond the DNN,
and the DNN's own answer to the new task (its hysteresis at the new amplitude, its dynamics at the new rate)
takes the place of the linear one:

    generator = "dnn_reference"
    generator_options = { source = "results/sine100", family = "tasks" }
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .ident.inverse import LinearInverseGenerator
from .results import read_given_signals
from .roles import Command
from .scenario import DNN_OPTIONS, ScenarioError
from .run_folder import PLAYER_TABLE, RunFolderError, load_reference
from .waves import KINDS as WAVE_KINDS, WaveError, wave

FIT_TOLERANCE = 0.02      # the largest rms misfit of the mapped source task, a share of the new task's peak-to-peak
AT_REST = 1e-6            # a share of the peak-to-peak: the sample where a task starts (and stops) moving
MAX_CSV_BYTES = 200 * 1024 ** 2


class TransferError(ValueError):
    """A source that cannot start this task: the message names the file and why."""


@dataclass
class Source:
    """The learnt reference a transfer starts from: x_d and x_r on the time base t, and where they came from."""
    t: np.ndarray
    x_d: np.ndarray
    x_r: np.ndarray
    where: str
    span: tuple[float, float] | None = None     # [s] the wave's own part (a run of a periodic task); None: moving_span

    @property
    def step(self) -> float:
        """Its sample time [s]."""
        return float(np.median(np.diff(self.t)))


def read_source(source: str | Path, method: str | None = None, iteration: int | None = None) -> Source:
    """The learnt reference in `source`: a run folder's (its method's kept or asked-for iteration), a CSV's
    (columns time, x_d, x_r) or a reference-player FMU's table."""
    path = Path(source)
    if path.is_dir():
        try:
            kept = load_reference(path, iteration, method)
        except RunFolderError as e:
            raise TransferError(str(e)) from None
        if kept.x_d is None:
            raise TransferError(f"{kept.source}: no column 'x_d' (the task the reference was learnt on)")
        traj = kept.trajectory
        return Source(kept.t, kept.x_d, kept.x_r, f"{path} (method {kept.method!r}, iteration {kept.iteration})",
                      wave_span(traj.kind, traj.wave, kept.step))
    if method is not None or iteration is not None:
        raise TransferError(f"{path}: method and iteration pick from a run folder; this is not one")
    if not path.exists():
        raise TransferError(f"{path}: not found (a run folder, a CSV of time, x_d, x_r, or a player FMU)")
    try:
        cols = _player_table(path) if path.suffix == ".fmu" else \
            read_given_signals(path, MAX_CSV_BYTES, ("time", "x_d", "x_r"))
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise TransferError(f"{path}: {e}") from None
    t, x_d, x_r = cols["time"], cols["x_d"], cols["x_r"]
    if len(t) < 3 or not all(np.all(np.isfinite(c)) for c in (t, x_d, x_r)) or np.any(np.diff(t) <= 0):
        raise TransferError(f"{path}: needs at least 3 rows of finite values with increasing time")
    return Source(t, x_d, x_r, str(path))


def _player_table(path: Path) -> dict[str, np.ndarray]:
    """The table of a reference-player FMU (`reflearn export RUN --reference fmu`: resources/reference.csv),
    read from the archive after its checks (fmi.archive), never run; ValueError naming what is missing."""
    import tempfile
    import zipfile
    from .fmi.archive import check_archive
    from fmpy import read_model_description
    member = f"resources/{PLAYER_TABLE}"
    if member not in check_archive(path):
        raise ValueError(f"no {member}: not a reference-player FMU of `reflearn export RUN --reference fmu`")
    unit = {v.name: v.unit for v in read_model_description(str(path), validate=False).modelVariables}.get("x_r")
    if unit not in (None, "um"):
        raise ValueError(f"its x_r is in {unit} (exported with --plant-units); a source is in um: export the "
                         "player without --plant-units")
    with zipfile.ZipFile(path) as z, tempfile.TemporaryDirectory(prefix="reflearn_player_") as tmp:
        if z.getinfo(member).file_size > MAX_CSV_BYTES:
            raise ValueError(f"{member} is over {MAX_CSV_BYTES} bytes")
        table = Path(tmp) / PLAYER_TABLE
        table.write_bytes(z.read(member))
        try:
            return read_given_signals(table, MAX_CSV_BYTES, ("time", "x_d", "x_r"))
        except ValueError as e:
            raise ValueError(f"{member}: {e}" + ("; a player exported before its table held the task x_d: "
                                                  "export it again" if "'x_d'" in str(e) else "")) from None


def wave_span(kind: str, params: dict, sample_time: float) -> tuple[float, float] | None:
    """(start, end) [s] of a periodic task's wave itself, between its approach moves; None for another kind."""
    if kind not in WAVE_KINDS:
        return None
    try:
        task = wave(kind, params, sample_time)
    except WaveError:
        return None
    return float(task.t[task.moving.start]), float(task.t[task.moving.stop - 1])


def moving_span(t: np.ndarray, x: np.ndarray) -> tuple[float, float]:
    """(start, end) [s]: the last sample at rest before x first moves and the first at rest after it last moves."""
    tol = AT_REST * max(float(np.ptp(x)), 1e-12)
    moving = np.flatnonzero((np.abs(x - x[0]) > tol) | (np.abs(x - x[-1]) > tol))
    if len(moving) == 0:
        return float(t[0]), float(t[-1])
    return float(t[max(moving[0] - 1, 0)]), float(t[min(moving[-1] + 1, len(t) - 1)])


@dataclass
class TaskMap:
    """x_d(t) = amplitude x_d,src(source_time(t)) + offset: how the new task relates to the source's."""
    amplitude: float
    offset: float
    rate: float             # source seconds per task second
    start: float            # the task's start of motion [s]
    source_start: float     # the source's [s]
    misfit: float           # rms of what the map leaves, a share of the task's peak-to-peak

    def source_time(self, t: np.ndarray) -> np.ndarray:
        """The source's time of each task time (before its first sample or after its last: those)."""
        return self.source_start + self.rate * (np.asarray(t, float) - self.start)


def _affine(src: Source, t: np.ndarray, x_d: np.ndarray, source_start: float, rate: float, start: float):
    """(a, b, misfit) of x_d ~ a x_d,src(source_start + rate (t - start)) + b over the samples given."""
    mapped = np.interp(source_start + rate * (t - start), src.t, src.x_d)
    design = np.column_stack([mapped, np.ones_like(mapped)])
    (a, b), *_ = np.linalg.lstsq(design, x_d, rcond=None)
    return float(a), float(b), float(np.sqrt(np.mean((design @ [a, b] - x_d) ** 2)) / max(float(np.ptp(x_d)), 1e-12))


def fit_map(src: Source, t: np.ndarray, x_d: np.ndarray, span: tuple[float, float] | None = None) -> TaskMap:
    """The TaskMap of the task (t, x_d) onto the source's (module docstring); span: the task's wave [s]. The
    spans give the first guess of the time map; its shift and rate are then refined to the least misfit (a
    span found by moving_span starts a little late where a wave leaves rest smoothly)."""
    from scipy.optimize import minimize     # deferred: scipy.optimize only where a reference is carried
    start, end = span or moving_span(t, x_d)
    s_start, s_end = src.span or moving_span(src.t, src.x_d)
    if end <= start or s_end <= s_start:
        raise TransferError(f"{src.where}: {'the source' if s_end <= s_start else 'this task'} does not move")
    inside = (t >= start) & (t <= end)
    rate = (s_end - s_start) / (end - start)
    tt, xx = t[inside], x_d[inside]
    step = src.step
    best = minimize(lambda p: _affine(src, tt, xx, s_start + p[0] * step, rate * (1 + p[1]), start)[2], [0.0, 0.0],
                    method="Nelder-Mead", options={"xatol": 1e-3, "fatol": 1e-7, "initial_simplex":
                                                   [[0, 0], [20, 0], [0, 0.01]]})
    s_start, rate = s_start + best.x[0] * step, rate * (1 + best.x[1])
    a, b, misfit = _affine(src, tt, xx, s_start, rate, start)
    return TaskMap(a, b, float(rate), start, s_start, misfit)


class ReferenceTransfer:
    """The generator of generator = "reference" and "dnn_reference" (module docstring): source (a run folder or
    a CSV), method and iteration (of a run folder), `base` the generator L the learnt residual is taken over
    (the identified loop's inverse, or the DNN); span: the task's wave [s] (wave_span)."""

    def __init__(self, source: str, base, method: str | None = None, iteration: int | None = None,
                 sample_time: float | None = None, span: tuple[float, float] | None = None):
        self.source, self.span = read_source(source, method, iteration), span
        self.base = base
        step = self.source.step
        if sample_time is not None and abs(step - sample_time) > 1e-6 * sample_time:
            raise TransferError(f"{self.source.where}: learnt at a {step:g} s step; this plant steps at "
                                f"{sample_time:g} s (a reference carries to the stage it was learnt on)")
        self.map: TaskMap | None = None
        residual = self.source.x_r - self.base.generate(self.source.t, self.source.x_d).x_r
        self.residual = residual - residual[0]          # what the learner found beyond the base

    def generate(self, t, x_d) -> Command:
        t, x_d = np.asarray(t, float), np.asarray(x_d, float)
        m = self.fit(t, x_d)
        if not m.misfit <= FIT_TOLERANCE:
            raise TransferError(f"{self.source.where}: this task is not the source's waveform at another amplitude, "
                                f"offset or rate (the best such map leaves {100 * m.misfit:.1f} % of its "
                                f"peak-to-peak, {100 * FIT_TOLERANCE:g} % allowed)")
        return self.carry(t, x_d, m)

    def fit(self, t: np.ndarray, x_d: np.ndarray) -> TaskMap:
        """The map of the task (t, x_d) onto the source's task, its misfit not checked."""
        if np.ndim(x_d) != 1:
            raise TransferError(f"{self.source.where}: a learnt reference carries to a task of one axis")
        return fit_map(self.source, t, x_d, self.span)

    def carry(self, t: np.ndarray, x_d: np.ndarray, m: TaskMap) -> Command:
        """The reference for the task under the map m: the base's, plus the learnt residual carried."""
        self.map = m
        carried = np.interp(m.source_time(t), self.source.t, self.residual)
        return Command(x_r=self.base.generate(t, x_d).x_r + m.amplitude * carried)


SHAPE_KEPT = 0.05       # |amplitude - 1| and |rate - 1| of a map at most this: the source's task, shifted


class ChosenStart:
    """The generator of generator = "best_start": of the starts there are for a task, the one its map onto the
    source's task predicts the lower first-trial error for. Its DNN is trained with the source run's pairs added
    (registry's learns_source: what the source's learners converged to, reflearn.experience).

    - No source, or a task the source's waveform does not map onto (another waveform): the DNN.
    - The source's task shifted (amplitude and rate within SHAPE_KEPT of the source's; the same task too): the
      reference carried over the linear inverse. The stage's hysteresis depends on the path, not on where the
      path lies, so the shifted task needs the learnt reference shifted, which is what the linear inverse's
      part gives; the DNN's own error differs between the two centres, and carried over it that difference
      stays.
    - The amplitude or the rate changed: the reference carried over the DNN, which answers the new amplitude's
      hysteresis and the new rate's dynamics itself, the learnt residual beyond it added.

    Measured on three transfer tables (docs/transfer.md): the shifted-task branch is the best start on every
    offset sine and worse than a DNN start on 9 of 11 offset triangles, sawtooths and multisines; the rule is
    a first predictor, not a settled one. `choice` says which it took and why once generate has run."""

    def __init__(self, dnn, linear, source: str | None = None, method: str | None = None,
                 iteration: int | None = None, sample_time: float | None = None,
                 span: tuple[float, float] | None = None):
        self.dnn, self.choice = dnn, None
        self.carried = None if source is None else {
            name: ReferenceTransfer(source, base, method, iteration, sample_time, span)
            for name, base in (("linear", linear), ("dnn", dnn))}

    def generate(self, t, x_d) -> Command:
        t, x_d = np.asarray(t, float), np.asarray(x_d, float)
        if self.carried is None:
            self.choice = "the DNN (no source)"
            return self.dnn.generate(t, x_d)
        m = self.carried["linear"].fit(t, x_d)
        if not m.misfit <= FIT_TOLERANCE:
            self.choice = (f"the DNN (the source's waveform leaves {100 * m.misfit:.1f} % of this task's "
                           "peak-to-peak: another waveform)")
            return self.dnn.generate(t, x_d)
        shifted = abs(m.amplitude - 1) <= SHAPE_KEPT and abs(m.rate - 1) <= SHAPE_KEPT
        how = f"amplitude {m.amplitude:.3g}x, rate {m.rate:.3g}x, offset {m.offset:.2f} um"
        self.choice = (f"the learnt reference carried over the linear inverse (the source's task shifted: {how})"
                       if shifted else f"the learnt reference carried over the DNN ({how})")
        return self.carried["linear" if shifted else "dnn"].carry(t, x_d, m)


TRANSFER_OPTIONS = ("source", "method", "iteration")      # the generator_options that say what is carried


def _split_options(prepared, file, required: bool = True) -> tuple[dict, dict]:
    """(the TRANSFER_OPTIONS given, the others) of the method's generator_options; a source that is not a path
    is refused, and so is none where `required`."""
    method = prepared.method
    opts = dict(method.generator_options)
    if not isinstance(opts.get("source"), str) and (required or "source" in opts):
        raise ScenarioError(file, "method.generator_options.source", f"method {method.name}: generator "
                            f"{method.generator!r} {'needs' if required else 'takes'} the run folder or CSV of a "
                            "learnt reference")
    return {k: opts.pop(k) for k in TRANSFER_OPTIONS if k in opts}, opts


def _made(prepared, file, make):
    """make(), an option no part takes (a TypeError) refused naming generator_options."""
    try:
        return make()
    except TypeError as e:
        raise ScenarioError(file, "method.generator_options", f"method {prepared.method.name}: {e}") from None


def _task_span(resolved, plant):
    traj = resolved.trajectory
    return wave_span(traj.kind, traj.wave, plant.step)


def _method_dnn(prepared, opts: dict):
    """The DNN `prepare` trained or found (prepared.models[0]) with the method's options for it (its own
    generator_options, family, from_runs and seed, went into its training)."""
    from .dnn.generator import DnnGenerator      # deferred: onnxruntime only where a DNN is used
    return DnnGenerator(prepared.models[0], **{k: v for k, v in opts.items() if k not in DNN_OPTIONS})


def _transfer(prepared, resolved, plant, file, base_of):
    """ReferenceTransfer with the method's generator_options: TRANSFER_OPTIONS for the transfer, the others
    for `base_of(options)`, the base generator."""
    carried, opts = _split_options(prepared, file)
    return _made(prepared, file, lambda: ReferenceTransfer(base=base_of(opts), sample_time=plant.step,
                                                           span=_task_span(resolved, plant), **carried))


def best_start_generator(prepared, resolved, plant, file):
    """registry.GeneratorEntry's maker of "best_start" (prepares = ("inverse", "identified"): prepared.models
    holds the DNN's folder, then the identified model); generator_options: TRANSFER_OPTIONS (source optional)
    and the DNN's."""
    carried, opts = _split_options(prepared, file, required=False)
    return _made(prepared, file, lambda: ChosenStart(_method_dnn(prepared, opts), LinearInverseGenerator(
        prepared.models[1]), sample_time=plant.step, span=_task_span(resolved, plant), **carried))


def reference_generator(prepared, resolved, plant, file):
    """registry.GeneratorEntry's maker of "reference": over the identified model's inverse that `prepare` made
    (prepares = "identified"; generator_options.weight its regularisation)."""
    return _transfer(prepared, resolved, plant, file, lambda opts: LinearInverseGenerator(prepared.models[0], **opts))


def dnn_reference_generator(prepared, resolved, plant, file):
    """registry.GeneratorEntry's maker of "dnn_reference": over the DNN that `prepare` trained or found
    (prepares = "inverse")."""
    return _transfer(prepared, resolved, plant, file, lambda opts: _method_dnn(prepared, opts))
