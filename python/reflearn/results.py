"""A run folder: written atomically, readable while the run goes on or after it died.

results/<run>/
  scenario.json              the scenario as resolved (every default filled in)
  metrics.json               every metric of every finished iteration and method (RunMetrics below:
                             RunFolder.read_metrics / write_metrics)
  <method>/iter_NNN.csv      per-sample signals (time, x_d, x_r, u_ff, x; a scan's per axis: time, x_d,
                             x_r, u_ff_x, x, y_d, y_r, u_ff_y, y), fmpy.util.read_csv reads it
                             (run.signals = "csv", the default), or
  <method>/iter_NNN.npz      the same columns as float64 arrays (run.signals = "npz": numpy.load with
                             allow_pickle=False; about 10x faster to write for long trajectories)
  <method>/final_reference.csv   the reference kept at the end (best or converged)
  plots/*.png, report.md     written at the end by reflearn.report
"""
from __future__ import annotations

import contextlib
import copy
import fcntl
import hashlib
import io
import json
import math
import os
import re
import tempfile
import threading
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace as dataclass_replace
from pathlib import Path

import numpy as np

from .axes import SINGLE, Axes
from .metrics import QUOTED

def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


_UMASK_LOCK = threading.Lock()


def _umask() -> int:
    with _UMASK_LOCK:           # BackgroundWrites' thread writes files too: never leave it at 0 for another
        mask = os.umask(0)      # the only way to read it: set and restore
        os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_output(path: Path):
    """The one way this package replaces a file: yields a temporary path beside `path` (hidden,
    `.NAME.*.tmp`, which `--resume` cleans up after a kill) to write; when the block ends
    without an error it becomes `path` (a reader sees the old or the new file, never half of
    it, with the umask's mode), otherwise it is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())     # what open() gives a new file; mkstemp gives 0600
        os.replace(tmp, path)
    except BaseException as e:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(e, OSError) and e.filename in (None, tmp):     # name the file, not its temporary
            e.filename = str(path)
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write a file so that a reader sees the old or the new one, never half of it."""
    with atomic_output(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())


def save_figure(fig, path: Path) -> Path:
    """Write a matplotlib figure as PNG atomically (atomic_write_bytes) and close it."""
    import matplotlib.pyplot as plt      # deferred: already loaded by whoever made `fig`
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return path


def finite_json(data):
    """data with every NaN or Inf float replaced by None: what JSON can hold (null)."""
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {k: finite_json(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [finite_json(v) for v in data]
    return data


def write_json(path: Path, data) -> None:
    """JSON as the standard has it: a NaN or Inf is written as null, never as NaN or Infinity."""
    atomic_write_text(path, json.dumps(finite_json(data), indent=2, sort_keys=False, allow_nan=False) + "\n")


def safe_name(name: str) -> str:
    """A name as a folder name: never '.', '..' or a path (scenario.py checks that names stay distinct)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_.") or "method"


class FolderBusy(RuntimeError):
    """Another process holds a folder's lock."""


@contextlib.contextmanager
def exclusive_lock(path: Path, busy: str):
    """An exclusive lock (flock) on the file `path` while the block runs; a second holder is refused at once
    with FolderBusy(busy). The lock goes with the process: a killed holder leaves no stale lock."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "ab") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise FolderBusy(busy) from None
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def write_signals(path: Path, columns: dict[str, np.ndarray]) -> None:
    names = list(columns)
    data = np.column_stack([np.asarray(columns[c], dtype=float) for c in names])
    lines = [",".join(names)] + [",".join(f"{v:.12g}" for v in row) for row in data]
    atomic_write_text(path, "\n".join(lines) + "\n")


def read_signals(path: Path) -> dict[str, np.ndarray]:
    """Columns of a signals file as float arrays: a CSV with a header line (write_signals), or
    an .npz (write_npz, read with allow_pickle=False). OSError / ValueError when unreadable."""
    path = Path(path)
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            return {k: np.atleast_1d(np.asarray(z[k], dtype=float)) for k in z.files}
    data = np.genfromtxt(path, delimiter=",", names=True)
    if data.dtype.names is None:
        raise ValueError(f"{path}: no header line with column names")
    return {n: np.atleast_1d(np.asarray(data[n], dtype=float)) for n in data.dtype.names}


def read_given_signals(path: Path, max_bytes: int, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    """read_signals of a file a user names: a regular file of at most max_bytes with the `columns`; ValueError
    saying what is wrong (an empty or ragged file included, not a numpy warning), OSError when unreadable."""
    path = Path(path)
    if not path.is_file() or path.stat().st_size > max_bytes:
        raise ValueError(f"not a regular file of at most {max_bytes} bytes")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            data = read_signals(path)
        except Warning as e:
            raise ValueError(str(e)) from None
    missing = [c for c in columns if c not in data]
    if missing:
        raise ValueError(f"no column {', '.join(map(repr, missing))} (needs {', '.join(columns)})")
    return data


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """numpy .npz, atomically (read back with allow_pickle=False). Written straight into the file:
    through a BytesIO it took 2.5x as long (`reflearn bench`, parts of an iteration)."""
    with atomic_output(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **{k: np.asarray(v) for k, v in arrays.items()})
            f.flush()
            os.fsync(f.fileno())


class DigestMismatch(ValueError):
    """A file that does not match the sha256 recorded for it."""


def read_npz(path: Path, sha256: str | None = None) -> dict[str, np.ndarray]:
    """An .npz as arrays (allow_pickle=False), read once: checked against `sha256` first where one
    is given (DigestMismatch), so that the bytes checked are the bytes loaded."""
    data = Path(path).read_bytes()
    if sha256 is not None and hashlib.sha256(data).hexdigest() != sha256:
        raise DigestMismatch(f"{path}: does not match its recorded sha256")
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


class BackgroundWrites:
    """Writes on one background thread, in the order submitted, so that they overlap the work that
    follows (the plant's C loop releases the GIL). After the first failure the later ones are
    skipped (a checkpoint is never written after one that failed); check() or wait() raises it once.
    What is submitted must not change afterwards: pass copies."""

    def __init__(self):
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="reflearn-writes")
        self._pending = []
        self._error: BaseException | None = None
        self._reported = False
        self._lock = threading.Lock()

    def submit(self, fn, *args) -> None:
        self.check()
        self._pending = [f for f in self._pending if not f.done()]
        self._pending.append(self._pool.submit(self._run, fn, args))

    def _run(self, fn, args) -> None:
        with self._lock:
            if self._error is not None:
                return
        try:
            fn(*args)
        except BaseException as e:
            with self._lock:
                self._error = e

    def check(self) -> None:
        """Raise the first failure, once (without waiting); later writes stay skipped."""
        with self._lock:
            error = None if self._reported else self._error
            self._reported = self._reported or error is not None
        if error is not None:
            raise error

    def wait(self) -> None:
        """Block until everything submitted is written; raise the first failure."""
        for f in self._pending:
            f.result()
        self._pending = []
        self.check()

    def close(self) -> None:
        try:
            self.wait()
        finally:
            self._pool.shutdown()


# ---------------- metrics.json as objects ----------------
# metrics.json: {name, description, scenario_sha256, plant, step, samples, noise_floor_rms, methods: {NAME:
# {iterations: [{e_max, e_rms, e_raver[, e_rms_pp, e_max_pp][, e_rms_window, e_max_window][, e_max_true, e_rms_true,
# e_raver_true]}], status, [trials,] [model,
# model_mismatch,] [generator_seconds,] [convergence,] [final_iteration,] [iteration_seconds,] [message]}}}.
# The master writes it through these objects and every reader reads it through them; to_json gives the file's
# tables (a NaN or Inf is written as null and reads back as None), keys another version wrote are kept.

STATUSES = ("running", "done", "converged", "stopped", "failed")
_TRACKING = ("e_max", "e_rms", "e_raver")


@dataclass
class IterationMetrics:
    """One iteration's tracking error, Eqs. 39-42: e_max and e_rms [um], e_raver [%] (None: not finite
    when written), and `true`: the same of the noise-free x_true where the plant has one (the record only:
    learners see x). `quoted`: the metrics as stage users quote them (metrics.QUOTED: e_rms_pp, e_max_pp [% of
    x_d's peak-to-peak], e_rms_window, e_max_window [um] over a scan line's window), those the run computed
    (none in a metrics.json written before them)."""
    e_max: float | None
    e_rms: float | None
    e_raver: float | None
    true: IterationMetrics | None = None
    axes: dict[str, IterationMetrics] | None = None    # several axes: each axis's (the fields above: the contour's)
    quoted: dict[str, float | None] = field(default_factory=dict)

    @classmethod
    def from_tracking(cls, m: dict, true: dict | None = None) -> IterationMetrics:
        """From metrics.run_metrics of x (and of x_true)."""
        axes = None
        if "axes" in m:
            axes = {a: cls.from_tracking(ma, None if true is None else true["axes"][a]) for a, ma in m["axes"].items()}
        return cls(m["e_max"], m["e_rms"], m["e_raver"], None if true is None else cls.from_tracking(
            {k: true[k] for k in _TRACKING}), axes, {k: m[k] for k in QUOTED if k in m})

    def to_json(self) -> dict:
        out = {k: getattr(self, k) for k in _TRACKING}
        out.update(self.quoted)
        if self.true is not None:
            out.update({f"{k}_true": getattr(self.true, k) for k in _TRACKING})
        if self.axes is not None:
            out["axes"] = {a: it.to_json() for a, it in self.axes.items()}
        return out

    @classmethod
    def from_json(cls, data: dict) -> IterationMetrics:
        true = None
        if any(f"{k}_true" in data for k in _TRACKING):
            true = cls(*(data.get(f"{k}_true") for k in _TRACKING))
        axes = {a: cls.from_json(d) for a, d in data["axes"].items()} if isinstance(data.get("axes"), dict) else None
        return cls(*(data.get(k) for k in _TRACKING), true, axes, {k: data[k] for k in QUOTED if k in data})


@dataclass
class MethodResult:
    """One method's entry in metrics.json: its iterations, status (STATUSES) and the note on it."""
    iterations: list[IterationMetrics] = field(default_factory=list)
    status: str = "running"
    trials: list[dict] | None = None          # `reflearn trial`: one record per recorded trial
    model: str | None = None                  # the model folder its generator used
    model_mismatch: list[str] | None = None   # the key fields that differ (reuse_model = true)
    generator_seconds: float | None = None
    convergence: dict | None = None           # |Q(1 - L G)| of a model-based learner (learn.convergence)
    final_iteration: int | None = None        # the kept iteration (best or converged)
    iteration_seconds: list[float] | None = None
    iteration_parts: dict[str, list[float]] | None = None   # seconds of each part of each iteration (master)
    message: str | None = None                # why it stopped or failed
    start: str | None = None                  # what its generator chose to start from, and why (best_start)
    extra: dict = field(default_factory=dict)   # keys of another version, kept as they are

    def snapshot(self) -> MethodResult:
        """A copy that later appends and edits of this one do not change (its lists and dicts copied, the
        IterationMetrics in them shared: they are not changed once appended); cheaper than a deep copy."""
        return dataclass_replace(self, iterations=list(self.iterations),
                                   iteration_seconds=None if self.iteration_seconds is None else list(self.iteration_seconds),
                                   iteration_parts=None if self.iteration_parts is None else
                                   {k: list(v) for k, v in self.iteration_parts.items()},
                                   extra=dict(self.extra))

    def kept_iteration(self) -> int:
        """The kept iteration (final_iteration; the last one where it is not set), 0 when none ran."""
        return self.final_iteration or len(self.iterations)

    def kept(self) -> IterationMetrics | None:
        return self.iterations[self.kept_iteration() - 1] if self.iterations else None

    def to_json(self) -> dict:
        out = {"iterations": [it.to_json() for it in self.iterations], "status": self.status}
        for name in _METHOD_OPTIONAL:
            if getattr(self, name) is not None:
                out[name] = copy.deepcopy(getattr(self, name))
        return {**out, **copy.deepcopy(self.extra)}

    @classmethod
    def from_json(cls, data: dict) -> MethodResult:
        """TypeError naming the field whose value a metrics.json cannot hold (a final_iteration that is no count)."""
        known = {"iterations", "status", *_METHOD_OPTIONAL}
        j = data.get("final_iteration")
        if j is not None and (not isinstance(j, int) or isinstance(j, bool) or j < 0):
            raise TypeError(f"final_iteration {j!r} is not an iteration number")
        if not isinstance(data.get("iterations", []), list) or not isinstance(data.get("status", ""), str):
            raise TypeError("iterations (a list) or status (a string) of another type")
        return cls([IterationMetrics.from_json(it) for it in data.get("iterations", [])], data.get("status", ""),
                   **{k: copy.deepcopy(data[k]) for k in _METHOD_OPTIONAL if k in data},
                   extra={k: copy.deepcopy(v) for k, v in data.items() if k not in known})


_METHOD_OPTIONAL = ("trials", "model", "model_mismatch", "generator_seconds", "convergence", "final_iteration",
                    "iteration_seconds", "iteration_parts", "message", "start")


@dataclass
class RunMetrics:
    """metrics.json of a run folder: the run, its plant and sample grid, and each method's result."""
    name: str = ""
    description: str = ""
    scenario_sha256: str = ""
    plant: str = ""                   # the plant FMU's file name (or "a real stage ...")
    step: float | None = None         # sample time [s]
    samples: int = 0                  # samples per iteration
    noise_floor_rms: float | None = None   # the plant's noise_rms parameter [um], where it has one
    methods: dict[str, MethodResult] = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        out = {k: getattr(self, k) for k in _RUN_FIELDS}
        out["methods"] = {n: m.to_json() for n, m in self.methods.items()}
        return {**out, **copy.deepcopy(self.extra)}

    @classmethod
    def from_json(cls, data: dict) -> RunMetrics:
        """ValueError when `data` is not the table of a metrics.json (naming the field of another type)."""
        try:
            for k in _RUN_FIELDS:
                ok, what = _RUN_FIELD_CHECKS[k]
                if k in data and not ok(data[k]):
                    raise TypeError(f"{k} {data[k]!r} is not {what}")
            return cls(**{k: data[k] for k in _RUN_FIELDS if k in data},
                       methods={n: MethodResult.from_json(m) for n, m in (data.get("methods") or {}).items()},
                       extra={k: copy.deepcopy(v) for k, v in data.items() if k not in (*_RUN_FIELDS, "methods")})
        except (TypeError, AttributeError, KeyError) as e:
            raise ValueError(f"not the table of a metrics.json: {e}") from None


def read_metrics(root: str | Path) -> RunMetrics:
    """A run folder's metrics.json as a RunMetrics; OSError / ValueError when it is missing or not one."""
    return RunMetrics.from_json(json.loads((Path(root) / "metrics.json").read_text()))


_RUN_FIELDS = ("name", "description", "scenario_sha256", "plant", "step", "samples", "noise_floor_rms")


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _text(v) -> bool:
    return isinstance(v, str)


# what each run field of a metrics.json must hold, and its name in a refusal (a tampered one is refused, not used)
_RUN_FIELD_CHECKS = {
    "name": (_text, "a string"), "description": (_text, "a string"), "scenario_sha256": (_text, "a string"),
    "plant": (_text, "a string"),
    "step": (lambda v: v is None or (_number(v) and v > 0), "a sample time in s (a positive number)"),
    "samples": (lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0, "a sample count"),
    "noise_floor_rms": (lambda v: v is None or (_number(v) and v >= 0), "a noise level in um (a number >= 0)")}


class RunFolder:
    def __init__(self, root: str | Path, signals: str = "csv"):
        if signals not in ("csv", "npz"):
            raise ValueError(f"signals must be 'csv' or 'npz', got {signals!r}")
        self.root = Path(root)
        self.signals = signals
        if self.root.exists() and not self.root.is_dir():
            raise NotADirectoryError(f"{self.root}: exists and is not a folder")
        self.root.mkdir(parents=True, exist_ok=True)

    def lock(self):
        """The run folder's lock (.lock): one `reflearn run` writes a folder at a time."""
        return exclusive_lock(self.root / ".lock", f"{self.root}: another `reflearn run` is writing this folder")

    def method_dir(self, method: str) -> Path:
        return self.root / safe_name(method)

    def iteration_csv(self, method: str, j: int) -> Path:
        return self.method_dir(method) / f"iter_{j:03d}.csv"

    def write_iteration(self, method: str, j: int, t, x_d, x_r, u_ff, x, axes: Axes = SINGLE) -> Path:
        """One iteration's signals: time, x_d, x_r, u_ff, x for one axis; for several, time and each axis's desired,
        reference, feedforward and measured columns (x_d, x_r, u_ff_x, x, y_d, y_r, u_ff_y, y)."""
        u = np.zeros_like(x_r) if u_ff is None else u_ff
        columns = {"time": t, **axes.named_columns(desired=x_d, reference=x_r, feedforward=u, measured=x)}
        path = self.iteration_csv(method, j)
        if self.signals == "npz":
            path = path.with_suffix(".npz")
            write_npz(path, columns)
        else:
            write_signals(path, columns)
        return path

    def read_iteration(self, method: str, j: int) -> dict[str, np.ndarray]:
        path = self.iteration_csv(method, j)
        return read_signals(path if path.exists() else path.with_suffix(".npz"))

    def write_metrics(self, metrics: RunMetrics | dict) -> None:
        """metrics.json: a RunMetrics (or any JSON table)."""
        write_json(self.root / "metrics.json", metrics.to_json() if isinstance(metrics, RunMetrics) else metrics)

    def read_metrics(self) -> RunMetrics:
        """metrics.json as a RunMetrics; OSError / ValueError when it is missing or not one."""
        return read_metrics(self.root)
