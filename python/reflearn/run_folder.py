"""A finished run folder read as data only (JSON, CSV, numpy files without pickles): its metrics, its
resolved scenario, and one method's reference at one iteration with what replays it (Kept). What
`reflearn export` writes from and what a method started from a learnt reference (generator = "reference")
reads. The reference is the kept one (metrics.json: methods[NAME].final_iteration) unless an iteration is
asked for; the method is the one with the lowest kept e_rms unless named."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .axes import AxisSignals
from .continuous import return_samples
from .results import RunMetrics, read_signals, safe_name
from .scenario import PlantSpec, RunSpec, Scenario, ScenarioError, TrajectorySpec
from .wiring import plant_profile, resolve_fmu

PLAYER_TABLE = "reference.csv"      # a reference-player FMU's table under resources/ (fmus/ReferencePlayer)


class RunFolderError(RuntimeError):
    """A run folder that cannot be read: the message names the file."""


@dataclass
class Kept:
    """One method's reference at one iteration, with what is needed to replay it."""
    run_dir: Path
    method: str
    iteration: int
    final_iteration: int
    t: np.ndarray
    x_r: np.ndarray
    u_ff: np.ndarray
    x_d: np.ndarray | None
    e_rms: float                  # of this iteration, as the run measured it [um]
    step: float                   # [s]
    plant: PlantSpec              # the scenario's [plant] as resolved
    parameters: dict = field(default_factory=dict)   # plant parameters of this iteration (noise seed included)
    source: Path | None = None    # the file the reference was read from
    axis: str = ""                # the axis of a scan (x or y); "" for a single-axis run
    noise_seed: int | None = None  # the sensor-noise seed of this iteration (its parameter: the plant's profile)
    trajectory: TrajectorySpec | None = None   # the run's [trajectory] (the task x_d is)
    gap: int | None = None        # a run never reset: the samples of its return move between iterations, else None
    repetitions: int = 1          # the method's iterations in the run


def read_json(path: Path) -> dict:
    if not path.exists():
        raise RunFolderError(f"{path}: not found (is {path.parent} a finished reflearn run folder?)")
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise RunFolderError(f"{path}: cannot be read as JSON: {e}") from None


def read_run_metrics(run_dir: Path) -> RunMetrics:
    """A run folder's metrics.json as a RunMetrics."""
    path = run_dir / "metrics.json"
    data = read_json(path)
    try:
        return RunMetrics.from_json(data)
    except ValueError as e:
        raise RunFolderError(f"{path}: not the metrics of a run ({e})") from None


def read_scenario(run_dir: Path) -> Scenario:
    """A run folder's scenario.json as the resolved scenario it was written from."""
    path = run_dir / "scenario.json"
    data = read_json(path)
    try:
        return Scenario.from_dict(data, path)
    except ScenarioError as e:
        raise RunFolderError(str(e)) from None
    except (TypeError, KeyError, AttributeError, ValueError) as e:
        raise RunFolderError(f"{path}: not a resolved scenario ({e!r})") from None


def _read_columns(path: Path) -> dict[str, np.ndarray]:
    try:
        return read_signals(path)
    except (OSError, ValueError, TypeError) as e:
        raise RunFolderError(f"{path}: cannot be read as signals: {e}") from None


def _choose_method(metrics: RunMetrics, method: str | None, path: Path) -> str:
    methods = metrics.methods
    kept = {n: e for n, e in methods.items() if e.final_iteration and e.iterations}
    if method is not None:
        if method not in methods:
            raise RunFolderError(f"{path}: no method {method!r} (methods: {', '.join(methods) or 'none'})")
        if method not in kept:
            raise RunFolderError(f"{path}: method {method!r} finished no iteration")
        return method
    if not kept:
        raise RunFolderError(f"{path}: no method finished an iteration")
    return min(kept, key=lambda n: kept[n].kept().e_rms)


def _axis_signals(scenario: Scenario, axis: str | None, path: Path) -> AxisSignals:
    """The signal names of the axis a scan's export is of (a single-axis run: x's)."""
    axes = scenario.axes
    if not axes.multi:
        if axis not in (None, "x"):
            raise RunFolderError(f"{path}: a single-axis run has no axis {axis!r}")
        return axes.signals[0]
    if axis not in axes.names:
        raise RunFolderError(f"{path}: a scan of the axes {', '.join(axes.names)}: name the axis to export "
                          f"(--axis {' or --axis '.join(axes.names)})" + ("" if axis is None else f", not {axis!r}"))
    return axes.signals[axes.names.index(axis)]


def load_reference(run_dir: str | Path, iteration: int | None = None, method: str | None = None,
                   axis: str | None = None) -> Kept:
    """The reference of `method` (default: lowest kept e_rms) at `iteration` (default: kept); of `axis`
    for a scan (its reference, feedforward and desired columns as x_r, u_ff, x_d; its own e_rms)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunFolderError(f"{run_dir}: not a folder")
    mpath = run_dir / "metrics.json"
    metrics = read_run_metrics(run_dir)
    scenario = read_scenario(run_dir)
    sig = _axis_signals(scenario, axis, run_dir / "scenario.json")
    name = _choose_method(metrics, method, mpath)
    entry = metrics.methods[name]
    final = int(entry.final_iteration)
    j = final if iteration is None else int(iteration)
    if not 1 <= j <= len(entry.iterations):
        raise RunFolderError(f"{mpath}: method {name!r} has iterations 1..{len(entry.iterations)}, not {j}")
    folder = run_dir / safe_name(name)
    candidates = [folder / f"iter_{j:03d}.csv", folder / f"iter_{j:03d}.npz"]
    if j == final:
        candidates.append(folder / "final_reference.csv")
    source = next((p for p in candidates if p.exists()), None)
    if source is None:
        raise RunFolderError(f"{candidates[0]}: not found (nor {', '.join(p.name for p in candidates[1:])})")
    cols = _read_columns(source)
    for c in ("time", sig.reference):
        if c not in cols:
            raise RunFolderError(f"{source}: no column {c!r} (columns: {', '.join(cols)})")
    t = cols["time"]
    cols = {"time": t, "x_r": cols[sig.reference], "u_ff": cols.get(sig.feedforward, np.zeros_like(t)),
            "x_d": cols.get(sig.desired)}
    u_ff = cols["u_ff"]
    if len(t) < 2 or not (len(cols["x_r"]) == len(u_ff) == len(t)) or not np.all(np.isfinite(cols["x_r"])):
        raise RunFolderError(f"{source}: needs at least two rows of finite time, x_r, u_ff")
    step = float(metrics.step or np.median(np.diff(t)))
    if np.max(np.abs(np.diff(t) - step)) > 1e-6 * step + 1e-12 * np.max(np.abs(t)):
        raise RunFolderError(f"{source}: the time column is not uniformly spaced at {step:g} s")
    methods = {m.name: m for m in scenario.methods}
    if scenario.plant is None or name not in methods:
        raise RunFolderError(f"{run_dir / 'scenario.json'}: no [plant] or no method {name!r}")
    plant = scenario.plant
    params = {**plant.parameters, **methods[name].parameters}
    it = entry.iterations[j - 1]
    e_rms = it.axes[sig.axis].e_rms if scenario.axes.multi and it.axes else it.e_rms
    run = scenario.run
    # a run never reset ran one noise stream, seeded in its iteration 1
    replay, seed = _replay_parameters(plant, params, run, j if run.reset else 1)
    try:
        gap = None if run.reset else return_samples(run.return_time, step)
    except ValueError as e:
        raise RunFolderError(f"{run_dir / 'scenario.json'}: run.return_time: {e}") from None
    return Kept(run_dir, name, j, final, t, cols["x_r"], u_ff, cols["x_d"], float(e_rms), step, plant,
                replay, source, sig.axis if scenario.axes.multi else "", seed, scenario.trajectory, gap,
                len(entry.iterations))


def _replay_parameters(plant: PlantSpec, params: dict, run: RunSpec, j: int) -> tuple[dict, int | None]:
    """The plant's parameters in iteration j, with the master's noise seed (base + j - 1; its parameter
    from the plant's profile), and that seed (None where the plant has no noise seed)."""
    md = _plant_description(plant)
    variables = {v.name: v for v in md.modelVariables}
    conventions = plant_profile(plant, plant_fmu(plant))
    seed = conventions.noise_seed_for(params, variables, j) if run.fresh_noise else None
    return (dict(params) if seed is None else {**params, conventions.noise_seed: seed}), seed


def plant_fmu(plant: PlantSpec, fmi_version: int | None = None) -> Path:
    """The run's plant FMU; a bundled plant in the FMI version asked for."""
    spec = plant.fmu
    if spec.startswith("bundled:"):
        return resolve_fmu(spec, fmi_version or plant.fmi_version)
    path = Path(spec)
    if not path.exists():
        raise RunFolderError(f"the run's plant FMU {path} is not found")
    return path


def _plant_description(plant: PlantSpec):
    from fmpy import read_model_description
    return read_model_description(str(plant_fmu(plant)), validate=False)


# ---- CSV and .mat ----
