"""Checkpoints: after every iteration a run folder holds what it takes to continue.

checkpoint/run.json          the scenario's digest (its output folder aside) and each FMU's sha256
checkpoint/<method>.json     iteration done, the method's metrics entry, best iteration, learner scalars,
                             the arrays file it belongs to with its sha256, and a sha256 digest of itself
checkpoint/<method>/iter_NNN.npz   the next command (x_r, u_ff), the best command, the learner's arrays, and
                             in a continuous run the plant FMU's serialized state (plant_state; its steps in JSON)

A checkpoint that does not match its digests is refused (CheckpointError), never half-used.

Everything is read back as data: JSON, and .npz with allow_pickle=False.
"""
from __future__ import annotations

import hashlib
import json
import zipfile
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


def save(folder: RunFolder, method: str, iteration: int, entry: MethodResult, learner_state: dict, command: Command,
         best, plant: tuple[bytes, int] | None = None) -> None:
    """The arrays under a name of their own (<method>/iter_NNN.npz), then the JSON naming them with their
    sha256 and its own digest; a crash between the two leaves the previous JSON and its arrays intact.
    plant: a continuous run's plant FMU state (FmuComponent.get_state: serialized bytes, steps)."""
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
    meta = {"iteration": iteration, "entry": finite_json(entry.to_json()), "best": finite_json([best[0], best[1]]),
            "learner": scalars, "arrays": f"{arr_dir.name}/{arr_path.name}",
            "arrays_sha256": hashlib.sha256(arr_path.read_bytes()).hexdigest()}
    if plant is not None:
        meta["plant_steps"] = int(plant[1])
    # the canonical text itself, its digest added: one serialization (a long run's entry is large: with indent
    # and a second pass, 52 ms an iteration at 1000 iterations)
    body = _canonical(meta)
    digest = hashlib.sha256(body.encode()).hexdigest()
    atomic_write_text(meta_path, body[:-1] + (", " if len(meta) else "") + f'"digest": "{digest}"}}')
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
    CheckpointError if it is damaged or was changed."""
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
    return {"iteration": meta["iteration"], "entry": MethodResult.from_json(meta["entry"]),
            "command": Command(arrays["x_r"], arrays.get("u_ff")),
            "best": (meta["best"][0], meta["best"][1], Command(arrays["best_x_r"], arrays.get("best_u_ff"))),
            "learner": state,
            "plant": (arrays["plant_state"].tobytes(), int(meta["plant_steps"])) if "plant_state" in arrays else None}
