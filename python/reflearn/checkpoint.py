"""Checkpoints: after every iteration a run folder holds what it takes to continue.

checkpoint/run.json          the scenario's digest (its output folder aside) and each FMU's sha256
checkpoint/<method>.json     iteration done, the method's metrics entry (without its per-iteration lists),
                             best iteration, learner scalars, the arrays file it belongs to with its sha256,
                             the log's length and chained sha256, and a sha256 digest of itself
checkpoint/<method>.log      one JSON line per iteration: its metrics and timings, appended (a long run's
                             checkpoint costs the same at iteration 1000 as at 1), each line's sha256 chained
                             to the one before
checkpoint/<method>/iter_NNN.npz   the next command (x_r, u_ff), the best command, the learner's arrays, and
                             in a continuous run the plant FMU's serialized state (plant_state; its steps in JSON)

A checkpoint that does not match its digests is refused (CheckpointError), never half-used.

Everything is read back as data: JSON, and .npz with allow_pickle=False.
"""
from __future__ import annotations

import hashlib
import json
import os
import zipfile
from dataclasses import replace as dataclass_replace
from pathlib import Path

import numpy as np

from .roles import Command
from .results import DigestMismatch, read_npz, MethodResult, RunFolder, atomic_write_text, finite_json, safe_name, write_json, write_npz
from .scenario import DIGEST_SCHEME, Scenario, ScenarioError


class CheckpointError(ValueError):
    """A checkpoint that is missing a part, unreadable, or does not match its digest: refused, never half-used."""


def _flatten(d: dict, prefix="") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def run_identity(resolved: Scenario, fmus: dict[str, Path], x_d: np.ndarray | None = None) -> dict:
    """What a resumed run must share with the interrupted one: the scenario (its output folder aside), the bytes
    of each FMU it uses by its role ("plant", "generator of M", "learner of M": two FMUs of one file name are
    two entries) and the desired trajectory's samples (a scan made by another version of reflearn.scans)."""
    scen = _scenario_identity(resolved)
    out = {"scenario": scen, "fmu_sha256": {role: hashlib.sha256(Path(p).read_bytes()).hexdigest()
                                            for role, p in fmus.items()}}
    if x_d is not None:
        out["trajectory_sha256"] = hashlib.sha256(np.ascontiguousarray(x_d, float).tobytes()).hexdigest()
    return out


def _scenario_identity(resolved: Scenario) -> dict:
    """The scenario's identity_dict without its output folder (a resumed run may be moved)."""
    scen = resolved.identity_dict()
    scen["run"].pop("out", None)
    return scen


def write_identity(folder: RunFolder, identity: dict) -> None:
    write_json(folder.root / "checkpoint" / "run.json", identity)


def check_identity(folder: RunFolder, identity: dict, file) -> None:
    path = folder.root / "checkpoint" / "run.json"
    if not path.exists():
        raise ScenarioError(file, "--resume", f"{folder.root} has no checkpoint to resume from")
    try:
        old = json.loads(path.read_text(encoding="utf-8"))
        old["scenario"], old["fmu_sha256"]
    except (ValueError, OSError, TypeError, KeyError) as e:
        raise CheckpointError(f"{path}: not a readable checkpoint ({e!r})") from None
    new = json.loads(json.dumps(identity))
    was = old["scenario"]
    if was.get("schema") != DIGEST_SCHEME:   # an older folder's run.json holds every key: read as this version would
        try:
            was = _scenario_identity(Scenario.from_dict(was, path))
        except (ScenarioError, TypeError, KeyError, AttributeError) as e:
            raise CheckpointError(f"{path}: not a readable checkpoint ({e})") from None
    a, b = _flatten(json.loads(json.dumps(was))), _flatten(new["scenario"])
    changed = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    if changed:
        raise ScenarioError(file, "--resume", "the scenario changed since the run started: " + ", ".join(changed))
    if "trajectory_sha256" in old and old["trajectory_sha256"] != new.get("trajectory_sha256"):
        raise ScenarioError(file, "--resume", "the desired trajectory's samples changed since the run started "
                            "(the same scenario made by another version of reflearn)")
    was_fmus, now = old["fmu_sha256"], new["fmu_sha256"]
    if "plant" not in was_fmus:      # an older run.json, keyed by file name (plant and generators only)
        now = {k: v for k, v in now.items() if not k.startswith("learner of ")}
        if sorted(was_fmus.values()) != sorted(now.values()):
            raise ScenarioError(file, "--resume", "an FMU changed since the run started: "
                                + ", ".join(sorted(was_fmus)))
    elif was_fmus != now:
        names = sorted(k for k in set(was_fmus) | set(now) if was_fmus.get(k) != now.get(k))
        raise ScenarioError(file, "--resume", "an FMU changed since the run started: " + ", ".join(names))


def _paths(folder: RunFolder, method: str) -> tuple[Path, Path]:
    base = folder.root / "checkpoint" / safe_name(method)
    return base.with_suffix(".json"), base


def _canonical(body: dict) -> str:
    return json.dumps(body, sort_keys=True, allow_nan=False)


def _digest(meta: dict) -> str:
    """sha256 of the checkpoint's JSON content (the digest field aside) in canonical form."""
    return hashlib.sha256(_canonical({k: v for k, v in meta.items() if k != "digest"}).encode()).hexdigest()


def split_learner_state(learner_state: dict) -> tuple[dict, dict]:
    """A learner's state() as (arrays, scalars): its arrays under "learner.NAME" for an .npz, the rest
    for JSON; join_learner_state is the inverse."""
    arrays = {f"learner.{k}": v for k, v in learner_state.items() if isinstance(v, np.ndarray)}
    return arrays, {k: v for k, v in learner_state.items() if not isinstance(v, np.ndarray)}


def join_learner_state(scalars: dict, arrays: dict) -> dict:
    """The learner's state (for its set_state) from the JSON scalars and the .npz arrays."""
    out = dict(scalars)
    out.update({k[len("learner."):]: v for k, v in arrays.items() if k.startswith("learner.")})
    return out


PER_ITERATION = ("iterations", "iteration_seconds", "iteration_parts")     # the entry's lists, in the log


class IterationLog:
    """checkpoint/<method>.log: the entry's per-iteration lists, one line an iteration, appended as the run goes;
    `lines` and `chain` (sha256 of the last line's chain and its text) are what a checkpoint's JSON records."""

    def __init__(self, folder: RunFolder, method: str):
        self.path = _paths(folder, method)[1].with_suffix(".log")
        self.lines, self.chain = 0, ""

    @staticmethod
    def _link(chain: str, line: str) -> str:
        return hashlib.sha256((chain + line).encode()).hexdigest()

    @staticmethod
    def row(entry: MethodResult, i: int) -> dict:
        """Iteration i (from 0) of the entry: its metrics, seconds and parts."""
        secs, parts = entry.iteration_seconds or [], entry.iteration_parts or {}
        return finite_json({"metrics": entry.iterations[i].to_json(), "seconds": secs[i] if i < len(secs) else None,
                            "parts": {k: v[i] for k, v in parts.items() if i < len(v)}})

    def extend(self, entry: MethodResult, upto: int) -> None:
        """Append the entry's iterations before `upto` not logged yet (fsync'd before the JSON naming them)."""
        if upto <= self.lines:
            return
        text = []
        for i in range(self.lines, upto):
            line = json.dumps(self.row(entry, i), sort_keys=True, allow_nan=False)
            self.chain = self._link(self.chain, line)
            text.append(line + "\n")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a" if self.lines else "w", encoding="utf-8") as f:    # a new run: a new log
            f.write("".join(text))
            f.flush()
            os.fsync(f.fileno())
        self.lines = upto

    def read(self, lines: int, chain: str, meta_path: Path) -> list[dict]:
        """The first `lines` lines' rows, checked against `chain`; lines after them (appended by a
        save whose JSON was never written) are cut off. CheckpointError when the log does not match."""
        try:
            with open(self.path, encoding="utf-8") as f:
                rows = [f.readline() for _ in range(lines)]
                keep = f.tell()
        except OSError as e:
            raise CheckpointError(f"{self.path}: not readable ({e}); remove the folder to start afresh") from None
        link = ""
        for row in rows:
            link = self._link(link, row.rstrip("\n"))
        if len(rows) != lines or not all(r.endswith("\n") for r in rows) or link != chain:
            raise CheckpointError(f"{self.path}: does not match the log sha256 in {meta_path.name}: changed or "
                                  "damaged; remove the folder to start afresh")
        with open(self.path, "r+b") as f:
            f.truncate(keep)
        self.lines, self.chain = lines, chain
        return [json.loads(r) for r in rows]


def _lists(rows: list[dict]) -> dict:
    """The entry's per-iteration lists from log rows (IterationLog.row)."""
    names = list(dict.fromkeys(k for d in rows for k in d["parts"]))      # (a part's list may end earlier)
    return {"iterations": [d["metrics"] for d in rows], "iteration_seconds": [d["seconds"] for d in rows],
            "iteration_parts": {k: [d["parts"][k] for d in rows if k in d["parts"]] for k in names}}


def save(folder: RunFolder, method: str, iteration: int, entry: MethodResult, learner_state: dict, command: Command,
         best, plant: tuple[bytes, int] | None = None, log: IterationLog | None = None, final: bool = False) -> None:
    """The arrays under a name of their own (<method>/iter_NNN.npz), then the JSON naming them with their
    sha256 and its own digest; a crash between the two leaves the previous JSON and its arrays intact.
    plant: a continuous run's plant FMU state (FmuComponent.get_state: serialized bytes, steps). log: the method's
    IterationLog, which takes the entry's per-iteration lists (None: they are in the JSON, as before it), but for
    the last iteration's, whose timings the master still adds to, which stays in the JSON (unless `final`)."""
    meta_path, arr_dir = _paths(folder, method)
    arrays = {"x_r": command.x_r, "best_x_r": best[2].x_r}
    if command.u_ff is not None:
        arrays["u_ff"] = command.u_ff
    if best[2].u_ff is not None:
        arrays["best_u_ff"] = best[2].u_ff
    learner_arrays, scalars = split_learner_state(learner_state)
    arrays.update(learner_arrays)
    if plant is not None:
        arrays["plant_state"] = np.frombuffer(plant[0], dtype=np.uint8)
    arr_path = arr_dir / f"iter_{iteration:03d}.npz"
    write_npz(arr_path, arrays)
    n = len(entry.iterations)
    if log is not None:
        log.extend(entry, n if final else n - 1)
        head = dataclass_replace(entry, iterations=[], iteration_seconds=None, iteration_parts=None)
        entry_json = {k: v for k, v in head.to_json().items() if k not in PER_ITERATION}
    else:
        entry_json = entry.to_json()
    meta = {"iteration": iteration, "entry": finite_json(entry_json), "best": finite_json([best[0], best[1]]),
            "learner": scalars, "arrays": f"{arr_dir.name}/{arr_path.name}",
            "arrays_sha256": hashlib.sha256(arr_path.read_bytes()).hexdigest()}
    if plant is not None:
        meta["plant_steps"] = int(plant[1])
    if log is not None:
        meta["log"] = {"lines": log.lines, "sha256": log.chain,
                       "pending": [IterationLog.row(entry, i) for i in range(log.lines, n)]}
    # the canonical text itself, its digest added: one serialization (a long run's entry is large: with indent
    # and a second pass, 52 ms an iteration at 1000 iterations)
    body = _canonical(meta)
    digest = hashlib.sha256(body.encode()).hexdigest()
    atomic_write_text(meta_path, body[:-1] + f', "digest": "{digest}"}}')
    for old in arr_dir.glob("iter_*.npz"):          # only the arrays the JSON names are kept
        if old != arr_path:
            old.unlink(missing_ok=True)


def _read_meta(meta_path: Path) -> dict:
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
        ok = isinstance(meta, dict) and meta.get("digest") == _digest(meta)
    except (ValueError, OSError, TypeError) as e:
        raise CheckpointError(f"{meta_path}: not a readable checkpoint ({e}); remove the folder to start afresh") \
            from None
    if not ok:
        raise CheckpointError(f"{meta_path}: does not match its digest: the checkpoint was changed or damaged "
                              "after it was written; remove the folder to start afresh")
    return meta


def load(folder: RunFolder, method: str) -> dict | None:
    """The method's last checkpoint, checked against its digests; None if it has none;
    CheckpointError if it is damaged or was changed. Its per-iteration lists come from the log where the JSON
    names one (what followed them in the log is cut off); "log" is then where it ends, (lines, chain)."""
    meta_path, arr_dir = _paths(folder, method)
    if not meta_path.exists():
        return None
    meta = _read_meta(meta_path)
    arr_path = arr_dir.parent / meta["arrays"]
    try:
        arrays = read_npz(arr_path, meta["arrays_sha256"])
    except DigestMismatch:
        raise CheckpointError(f"{arr_path}: does not match the sha256 in {meta_path.name}: changed or damaged") \
            from None
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise CheckpointError(f"{arr_path}: not a readable checkpoint ({e})") from None
    state = join_learner_state(meta["learner"], arrays)
    entry, log = meta["entry"], None
    if "log" in meta:
        log = IterationLog(folder, method)
        rows = log.read(int(meta["log"]["lines"]), str(meta["log"]["sha256"]), meta_path)
        entry = {**entry, **_lists(rows + list(meta["log"]["pending"]))}
    return {"iteration": meta["iteration"], "entry": MethodResult.from_json(entry),
            "command": Command(arrays["x_r"], arrays.get("u_ff")),
            "best": (meta["best"][0], meta["best"][1], Command(arrays["best_x_r"], arrays.get("best_u_ff"))),
            "learner": state, "log": None if log is None else (log.lines, log.chain),
            "plant": (arrays["plant_state"].tobytes(), int(meta["plant_steps"])) if "plant_state" in arrays else None}
