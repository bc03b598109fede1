"""Checkpoints: after every iteration a run folder holds what it takes to continue.

checkpoint/run.json          the scenario's digest (its output folder aside) and each FMU's sha256
checkpoint/<method>.json     iteration done, the method's metrics entry, best iteration, learner scalars
checkpoint/<method>.npz      the next command (x_r, u_ff), the best command, the learner's arrays

Everything is read back as data: JSON, and .npz with allow_pickle=False.
"""
from __future__ import annotations

import copy
import hashlib
import json
from pathlib import Path

import numpy as np

from .roles import Command
from .results import RunFolder, atomic_write_text, safe_name, write_json, write_npz
from .scenario import ScenarioError


def _flatten(d: dict, prefix="") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def run_identity(resolved: dict, fmus: list[Path]) -> dict:
    scen = copy.deepcopy(resolved)
    scen["run"].pop("out", None)
    return {"scenario": scen, "fmu_sha256": {str(p.name): hashlib.sha256(Path(p).read_bytes()).hexdigest()
                                             for p in fmus}}


def write_identity(folder: RunFolder, identity: dict) -> None:
    write_json(folder.root / "checkpoint" / "run.json", identity)


def check_identity(folder: RunFolder, identity: dict, file) -> None:
    path = folder.root / "checkpoint" / "run.json"
    if not path.exists():
        raise ScenarioError(file, "--resume", f"{folder.root} has no checkpoint to resume from")
    old = json.loads(path.read_text())
    new = json.loads(json.dumps(identity))
    a, b = _flatten(old["scenario"]), _flatten(new["scenario"])
    changed = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    if changed:
        raise ScenarioError(file, "--resume", "the scenario changed since the run started: " + ", ".join(changed))
    if old["fmu_sha256"] != new["fmu_sha256"]:
        names = sorted(k for k in set(old["fmu_sha256"]) | set(new["fmu_sha256"])
                       if old["fmu_sha256"].get(k) != new["fmu_sha256"].get(k))
        raise ScenarioError(file, "--resume", "the FMU changed since the run started: " + ", ".join(names))


def _paths(folder: RunFolder, method: str) -> tuple[Path, Path]:
    base = folder.root / "checkpoint" / safe_name(method)
    return base.with_suffix(".json"), base.with_suffix(".npz")


def save(folder: RunFolder, method: str, iteration: int, entry: dict, learner_state: dict, command: Command,
         best) -> None:
    meta_path, arr_path = _paths(folder, method)
    arrays = {"x_r": command.x_r, "best_x_r": best[2].x_r}
    if command.u_ff is not None:
        arrays["u_ff"] = command.u_ff
    if best[2].u_ff is not None:
        arrays["best_u_ff"] = best[2].u_ff
    scalars = {}
    for k, v in learner_state.items():
        if isinstance(v, np.ndarray):
            arrays[f"learner.{k}"] = v
        else:
            scalars[k] = v
    write_npz(arr_path, arrays)
    # the JSON is written last: it names the iteration the arrays belong to
    atomic_write_text(meta_path, json.dumps({"iteration": iteration, "entry": entry, "best": [best[0], best[1]],
                                             "learner": scalars}, indent=1))


def load(folder: RunFolder, method: str) -> dict | None:
    meta_path, arr_path = _paths(folder, method)
    if not meta_path.exists() or not arr_path.exists():
        return None
    meta = json.loads(meta_path.read_text())
    with np.load(arr_path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    state = dict(meta["learner"])
    state.update({k[len("learner."):]: v for k, v in arrays.items() if k.startswith("learner.")})
    return {"iteration": meta["iteration"], "entry": meta["entry"],
            "command": Command(arrays["x_r"], arrays.get("u_ff")),
            "best": (meta["best"][0], meta["best"][1], Command(arrays["best_x_r"], arrays.get("best_u_ff"))),
            "learner": state}
