"""The trial folder: what has been learnt from which recording, and which trial comes next.

DIR/
  trial.json                    the resolved scenario, sample time, lead samples, methods (written last by start)
  trajectory.npz                t [s], x_d [um] of the task ((N, 2) for a scan)
  scenario.json, metrics.json, report.md, plots/      as a `reflearn run` folder (reflearn.results.RunFolder)
  <method>/reference_NNN.{txt,csv,mat}                the reference to play in trial NNN (a scan: one table per
                                                      axis, reference_NNN_x.*, reference_NNN_y.*)
  <method>/iter_NNN.csv         trial NNN as learnt from: time, x_d, x_r (played), u_ff, x (recorded, resampled)
  <method>/final_reference.csv  the best reference so far
  <method>/state.json           trials done, status, best, recordings used (sha256 of the file and of its data),
                                the metrics entry, the learner's scalars, and which arrays file holds the rest
  <method>/state/trial_NNN.npz  after trial NNN: the next reference, the best one, the learner's arrays (a
                                scan: (N, 2) references; PerAxisLearner's keys x.NAME, y.NAME)

  derived.json                  the sha256 of each method's state.json that final_reference.csv, metrics.json,
                                report.md and plots/ show (written after them)

A trial is committed when state.json is replaced (atomically, last): it names (with its sha256) the arrays file
it belongs to. What an update writes before that for the trial it learns (iter_NNN, the next reference's tables,
state/trial_NNN.npz) carries the trial's number, and is removed again if the update stops before its commit
(remove_uncommitted, also run first by every later update and by `trial status`); what it writes after (the
files derived.json names) is written again wherever derived.json does not name the committed states. So a kill,
a full disk or an error at any point leaves the folder at the previous trial or the next, and the next command
settles it there. Arrays files of earlier trials are kept. An update holds an exclusive lock (flock on
trial.json) while it runs.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import re
import zipfile
from pathlib import Path

import numpy as np

from ..checkpoint import join_learner_state, split_learner_state
from ..results import DigestMismatch, FolderBusy, RunFolder, exclusive_lock, read_npz, safe_name, write_json, write_npz

FORMAT = "reflearn-trial/1"
DERIVED = "derived.json"
# the files of trial NNN (or of reference NNN) in a method's folder, by what makes them committed
_NUMBERED = {"iteration": re.compile(r"iter_(\d{3,})\.(csv|npz)"),
             "reference": re.compile(r"reference_(\d{3,})(_[A-Za-z0-9]+)?\.(txt|csv|mat)"),
             "arrays": re.compile(r"trial_(\d{3,})\.npz")}


class TrialError(ValueError):
    """A trial folder refuses an update (a duplicate or old recording, a stopped method, no folder)."""


class TrialFolder:
    def __init__(self, root: str | Path):
        self.root = Path(root)

    # ---- the folder ----
    @property
    def meta_path(self) -> Path:
        return self.root / "trial.json"

    def exists(self) -> bool:
        return self.meta_path.exists()

    def meta(self) -> dict:
        if not self.exists():
            raise TrialError(f"{self.root}: not a trial folder (no trial.json): start one with "
                             "`reflearn trial start SCENARIO --out DIR`")
        meta = _read_object(self.meta_path)
        if meta.get("format") != FORMAT:
            raise TrialError(f"{self.meta_path}: format {meta.get('format')!r}, expected {FORMAT!r}")
        methods = meta.get("methods")
        if not isinstance(methods, list) or not methods or not all(isinstance(m, str) for m in methods) or \
                not isinstance(meta.get("scenario"), dict):
            raise TrialError(f"{self.meta_path}: damaged: 'methods' (a list of names) and 'scenario' are required")
        return meta

    def run_folder(self, signals: str = "csv") -> RunFolder:
        return RunFolder(self.root, signals)

    @contextlib.contextmanager
    def lock(self):
        """An exclusive lock on the folder for one update (a second one at the same time is refused)."""
        self.meta()         # a trial folder, not just any folder
        try:
            with exclusive_lock(self.meta_path, ""):
                yield
        except FolderBusy:
            raise TrialError(f"{self.root}: another `reflearn trial update` is running on this folder") from None

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        path = self.root / "trajectory.npz"
        try:
            with np.load(path, allow_pickle=False) as z:
                t, x_d = np.array(z["t"], float), np.array(z["x_d"], float)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
            raise TrialError(f"{path}: damaged: {' '.join(str(e).split()) or type(e).__name__}") from None
        if t.ndim != 1 or len(t) < 2 or len(x_d) != len(t):
            raise TrialError(f"{path}: damaged: t and x_d of {len(t)} and {len(x_d)} samples")
        return t, x_d

    # ---- one method ----
    def method_dir(self, method: str) -> Path:
        return self.root / safe_name(method)

    def reference_stem(self, method: str, trial: int) -> Path:
        return self.method_dir(method) / f"reference_{trial:03d}"

    def state(self, method: str) -> dict:
        """state.json of `method`, checked: TrialError naming the file and the field where it is damaged."""
        path = self.method_dir(method) / "state.json"
        if not path.exists():
            raise TrialError(f"{path}: missing: the folder has no state for method {method!r}")
        state = _read_object(path)
        for key, ok in _STATE_FIELDS.items():
            if not ok(state.get(key)):
                raise TrialError(f"{path}: damaged: {key!r} is {state.get(key)!r}")
        return state

    def arrays(self, method: str, state: dict) -> dict[str, np.ndarray]:
        path = self.method_dir(method) / state["arrays"]
        try:
            return read_npz(path, state["arrays_sha256"])
        except DigestMismatch:
            raise TrialError(f"{path}: does not match the sha256 in state.json: the folder was changed by hand") \
                from None
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as e:
            raise TrialError(f"{path}: damaged: {' '.join(str(e).split()) or type(e).__name__}") from None

    def commit(self, method: str, state: dict, arrays: dict[str, np.ndarray], learner_state: dict) -> None:
        """Write the arrays of state['trials_done'] and then, atomically, state.json naming them."""
        learner_arrays, scalars = split_learner_state(learner_state)
        arrays = {**arrays, **learner_arrays}
        rel = f"state/trial_{state['trials_done']:03d}.npz"
        path = self.method_dir(method) / rel
        write_npz(path, arrays)
        state = {**state, "learner": scalars, "arrays": rel,
                 "arrays_sha256": hashlib.sha256(path.read_bytes()).hexdigest()}
        write_json(self.method_dir(method) / "state.json", state)

    # ---- what is committed, and what shows it ----
    def states_sha256(self, methods) -> dict[str, str]:
        return {m: hashlib.sha256((self.method_dir(m) / "state.json").read_bytes()).hexdigest() for m in methods}

    def derived_current(self, methods) -> bool:
        """Whether the derived files (DERIVED) show the committed states of `methods`."""
        try:
            return json.loads((self.root / DERIVED).read_text()).get("states_sha256") == self.states_sha256(methods)
        except (OSError, ValueError, AttributeError):
            return False

    def mark_derived(self, methods) -> None:
        write_json(self.root / DERIVED, {"states_sha256": self.states_sha256(methods)})

    def remove_uncommitted(self, methods) -> list[Path]:
        """Remove what an update that did not commit wrote: each method's iteration files and arrays past its
        trials done, reference tables past the next one, and the temporary files of interrupted writes
        (`.NAME.*.tmp`, but for the device's own folder). Returns what was removed."""
        removed = [p for p in self.root.rglob(".*.tmp")      # not the device's: `trial run` writes it unlocked
                   if p.is_file() and p.relative_to(self.root).parts[0] != "device"]
        for method in methods:
            done = self.state(method)["trials_done"]
            folder = self.method_dir(method)
            limits = {"iteration": done, "reference": done + 1, "arrays": done}
            for kind, pattern in _NUMBERED.items():
                where = folder / "state" if kind == "arrays" else folder
                removed += [p for p in where.glob("*") if (hit := pattern.fullmatch(p.name))
                            and int(hit.group(1)) > limits[kind]]
        for p in removed:
            p.unlink(missing_ok=True)
        return removed


def _read_object(path: Path) -> dict:
    """A JSON object from `path`, or a TrialError naming it (not JSON, not an object, unreadable)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise TrialError(f"{path}: damaged: not readable as JSON ({' '.join(str(e).split())})") from None
    if not isinstance(data, dict):
        raise TrialError(f"{path}: damaged: a JSON {type(data).__name__}, not an object")
    return data


_count = lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0  # noqa: E731
# state.json's fields and what each must be (an arrays path stays inside the method's state/ folder)
_STATE_FIELDS = {"trials_done": _count, "status": lambda v: v in ("learning", "converged", "stopped"),
                 "message": lambda v: isinstance(v, str), "recordings": lambda v: isinstance(v, list) and
                 all(isinstance(r, dict) and _count(r.get("trial")) for r in v),
                 "best": lambda v: v is None or (isinstance(v, dict) and _count(v.get("trial")) and
                                                 isinstance(v.get("e_rms"), (int, float))),
                 "entry": lambda v: isinstance(v, dict), "arrays_sha256": lambda v: isinstance(v, str),
                 "arrays": lambda v: isinstance(v, str) and _NUMBERED["arrays"].fullmatch(v.removeprefix("state/"))
                 is not None and v.startswith("state/")}


def learner_state(state: dict, arrays: dict[str, np.ndarray]) -> dict:
    """The learner's state (for its set_state) from state.json's scalars and the arrays file."""
    return join_learner_state(state.get("learner", {}), arrays)


def folder_digest(root: str | Path) -> dict[str, str]:
    """sha256 of every file under root, by relative path (tests compare it before and after a refusal)."""
    root = Path(root)
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}
