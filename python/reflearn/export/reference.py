"""Hand a finished run's learned reference x_r (with u_ff) to other tools: as CSV, as a
MATLAB .mat file or as a reference-player FMU (fmus/ReferencePlayer). The replayed closed
loop as SSP / OSP is reflearn.export.system; a trained DNN generator as a C FMU is
reflearn.export.generator.

The run folder is read as data only (JSON, CSV, numpy files without pickles). The
reference exported is the kept one (metrics.json: methods[NAME].final_iteration) unless
an iteration is asked for; the method is the one with the lowest kept e_rms unless named.

Units everywhere: time in s, x_r in um, u_ff in V (the master's signal units).
"""
from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..axes import AxisSignals, axis_signals
from ..fmi import build as fmubuild
from ..fmi.description import editor
from ..results import RunMetrics, atomic_write_bytes, atomic_write_text, read_signals, safe_name, write_json
from ..scenario import PlantSpec, RunSpec, Scenario, ScenarioError
from ..wiring import plant_profile, resolve_fmu

UNITS = {"time": "s", "x_r": "um", "u_ff": "V"}
PLAYER = "ReferencePlayer"
TABLE = "reference.csv"          # the player's table under resources/ (fmus/ReferencePlayer/model.c)
REFERENCE_FORMATS = ("csv", "mat", "fmu")


class ExportError(RuntimeError):
    """A run folder that cannot be exported: the message names the file."""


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


# ---- reading the run folder ----

def read_json(path: Path) -> dict:
    if not path.exists():
        raise ExportError(f"{path}: not found (is {path.parent} a finished reflearn run folder?)")
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ExportError(f"{path}: cannot be read as JSON: {e}") from None


def read_run_metrics(run_dir: Path) -> RunMetrics:
    """A run folder's metrics.json as a RunMetrics."""
    path = run_dir / "metrics.json"
    data = read_json(path)
    try:
        return RunMetrics.from_json(data)
    except ValueError as e:
        raise ExportError(f"{path}: not the metrics of a run ({e})") from None


def read_scenario(run_dir: Path) -> Scenario:
    """A run folder's scenario.json as the resolved scenario it was written from."""
    path = run_dir / "scenario.json"
    data = read_json(path)
    try:
        return Scenario.from_dict(data, path)
    except ScenarioError as e:
        raise ExportError(str(e)) from None
    except (TypeError, KeyError, AttributeError, ValueError) as e:
        raise ExportError(f"{path}: not a resolved scenario ({e!r})") from None


def _read_columns(path: Path) -> dict[str, np.ndarray]:
    try:
        return read_signals(path)
    except (OSError, ValueError, TypeError) as e:
        raise ExportError(f"{path}: cannot be read as signals: {e}") from None


def _choose_method(metrics: RunMetrics, method: str | None, path: Path) -> str:
    methods = metrics.methods
    kept = {n: e for n, e in methods.items() if e.final_iteration and e.iterations}
    if method is not None:
        if method not in methods:
            raise ExportError(f"{path}: no method {method!r} (methods: {', '.join(methods) or 'none'})")
        if method not in kept:
            raise ExportError(f"{path}: method {method!r} finished no iteration")
        return method
    if not kept:
        raise ExportError(f"{path}: no method finished an iteration")
    return min(kept, key=lambda n: kept[n].kept().e_rms)


def _axis_signals(scenario: Scenario, axis: str | None, path: Path) -> AxisSignals:
    """The signal names of the axis a scan's export is of (a single-axis run: x's)."""
    axes = scenario.axes
    if not axes.multi:
        if axis not in (None, "x"):
            raise ExportError(f"{path}: a single-axis run has no axis {axis!r}")
        return axes.signals[0]
    if axis not in axes.names:
        raise ExportError(f"{path}: a scan of the axes {', '.join(axes.names)}: name the axis to export "
                          f"(--axis {' or --axis '.join(axes.names)})" + ("" if axis is None else f", not {axis!r}"))
    return axes.signals[axes.names.index(axis)]


def load_reference(run_dir: str | Path, iteration: int | None = None, method: str | None = None,
                   axis: str | None = None) -> Kept:
    """The reference of `method` (default: lowest kept e_rms) at `iteration` (default: kept); of `axis`
    for a scan (its reference, feedforward and desired columns as x_r, u_ff, x_d; its own e_rms)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ExportError(f"{run_dir}: not a folder")
    mpath = run_dir / "metrics.json"
    metrics = read_run_metrics(run_dir)
    scenario = read_scenario(run_dir)
    sig = _axis_signals(scenario, axis, run_dir / "scenario.json")
    name = _choose_method(metrics, method, mpath)
    entry = metrics.methods[name]
    final = int(entry.final_iteration)
    j = final if iteration is None else int(iteration)
    if not 1 <= j <= len(entry.iterations):
        raise ExportError(f"{mpath}: method {name!r} has iterations 1..{len(entry.iterations)}, not {j}")
    folder = run_dir / safe_name(name)
    candidates = [folder / f"iter_{j:03d}.csv", folder / f"iter_{j:03d}.npz"]
    if j == final:
        candidates.append(folder / "final_reference.csv")
    source = next((p for p in candidates if p.exists()), None)
    if source is None:
        raise ExportError(f"{candidates[0]}: not found (nor {', '.join(p.name for p in candidates[1:])})")
    cols = _read_columns(source)
    for c in ("time", sig.reference):
        if c not in cols:
            raise ExportError(f"{source}: no column {c!r} (columns: {', '.join(cols)})")
    t = cols["time"]
    cols = {"time": t, "x_r": cols[sig.reference], "u_ff": cols.get(sig.feedforward, np.zeros_like(t)),
            "x_d": cols.get(sig.desired)}
    u_ff = cols["u_ff"]
    if len(t) < 2 or not (len(cols["x_r"]) == len(u_ff) == len(t)) or not np.all(np.isfinite(cols["x_r"])):
        raise ExportError(f"{source}: needs at least two rows of finite time, x_r, u_ff")
    step = float(metrics.step or np.median(np.diff(t)))
    if np.max(np.abs(np.diff(t) - step)) > 1e-6 * step + 1e-12 * np.max(np.abs(t)):
        raise ExportError(f"{source}: the time column is not uniformly spaced at {step:g} s")
    methods = {m.name: m for m in scenario.methods}
    if scenario.plant is None or name not in methods:
        raise ExportError(f"{run_dir / 'scenario.json'}: no [plant] or no method {name!r}")
    plant = scenario.plant
    params = {**plant.parameters, **methods[name].parameters}
    it = entry.iterations[j - 1]
    e_rms = it.axes[sig.axis].e_rms if scenario.axes.multi and it.axes else it.e_rms
    replay, seed = _replay_parameters(plant, params, scenario.run, j)
    return Kept(run_dir, name, j, final, t, cols["x_r"], u_ff, cols["x_d"], float(e_rms), step, plant,
                replay, source, sig.axis if scenario.axes.multi else "", seed)


def _replay_parameters(plant: PlantSpec, params: dict, run: RunSpec, j: int) -> tuple[dict, int | None]:
    """The plant's parameters in iteration j, with the master's noise seed (base + j - 1; its parameter
    from the plant's profile), and that seed (None where the plant has no noise seed)."""
    md = _plant_description(plant)
    variables = {v.name: v for v in md.modelVariables}
    conventions = plant_profile(plant, plant_fmu(plant))
    seed = conventions.noise_seed_for(params, variables, j) if run.fresh_noise else None
    return (dict(params) if seed is None else {**params, conventions.noise_seed: seed}), seed


# ---- the plant the run used ----

def plant_fmu(plant: PlantSpec, fmi_version: int | None = None) -> Path:
    """The run's plant FMU; a bundled plant in the FMI version asked for."""
    spec = plant.fmu
    if spec.startswith("bundled:"):
        return resolve_fmu(spec, fmi_version or plant.fmi_version)
    path = Path(spec)
    if not path.exists():
        raise ExportError(f"the run's plant FMU {path} is not found")
    return path


def _plant_description(plant: PlantSpec):
    from fmpy import read_model_description
    return read_model_description(str(plant_fmu(plant)), validate=False)


# ---- CSV and .mat ----

def provenance(kept: Kept) -> dict:
    """What reproduces the run's iteration when the reference is replayed: the plant FMU (path and
    sha256), its parameters of that iteration with the noise seed, the sample time and the e_rms."""
    fmu = plant_fmu(kept.plant)
    out = {"method": kept.method, "axis": kept.axis or None, "iteration": kept.iteration, "final_iteration": kept.final_iteration,
           "e_rms_um": kept.e_rms, "sample_time_s": kept.step, "sensor_noise_seed": kept.noise_seed,
           "plant_parameters": dict(kept.parameters), "plant_fmu": str(fmu),
           "plant_fmu_sha256": hashlib.sha256(fmu.read_bytes()).hexdigest()}
    return {k: v for k, v in out.items() if v is not None}


def signal_names(kept: Kept) -> tuple[str, str]:
    """The names of the exported reference and feedforward: x_r, u_ff; a scan's axis's own (y_r, u_ff_y),
    the plant's input names, so that a table fed by name drives that axis."""
    if not kept.axis:
        return "x_r", "u_ff"
    s = axis_signals(kept.axis, True)
    return s.reference, s.feedforward


def csv_text(kept: Kept, names: tuple[str, str] = ("x_r", "u_ff")) -> str:
    lines = [f"time,{names[0]},{names[1]}"]
    lines += [f"{a!r},{b!r},{c!r}" for a, b, c in zip(kept.t.tolist(), kept.x_r.tolist(), kept.u_ff.tolist())]
    return "\n".join(lines) + "\n"


def write_csv(kept: Kept, out: Path) -> Path:
    """time,x_r,u_ff (the plant's input names, a scan's axis's: time,y_r,u_ff_y; units s, um, V), rows with 17 significant digits
    (exact float64): fmpy.util.read_csv and `fmpy simulate --input-file` read it as it is.
    Units and provenance go beside it, in OUT.json."""
    out = Path(out)
    r, u = names = signal_names(kept)
    atomic_write_text(out, csv_text(kept, names))
    write_json(out.with_name(out.name + ".json"),
               {"units": {"time": "s", r: "um", u: "V"}, "run": str(kept.run_dir), **provenance(kept),
                "hold": "sample and hold: row k from t_k to t_k+1"})
    return out


def write_mat(kept: Kept, out: Path) -> Path:
    """MATLAB: column vectors time [s], x_r [um], u_ff [V] (a scan's axis y: y_r, u_ff_y); Ts [s]; `reference` = [time x_r u_ff]
    for a From Workspace block; `units` and `info` structs saying what is what (`info` also holds
    what reproduces the run: plant FMU and sha256, plant_parameters, noise_seed)."""
    from scipy.io import savemat
    col = lambda a: np.asarray(a, dtype=float).reshape(-1, 1)
    r, u = signal_names(kept)
    data = {
        "time": col(kept.t), r: col(kept.x_r), u: col(kept.u_ff), "Ts": float(kept.step),
        "reference": np.column_stack([kept.t, kept.x_r, kept.u_ff]).astype(float),
        "units": {"time": "s", r: "um", u: "V", "Ts": "s", "reference": "[s, um, V]"},
        "info": {"run": kept.run_dir.name, **provenance(kept),
                 "hold": "sample and hold: x_r(t) = x_r(k) for t_k <= t < t_k+1"},
    }
    buf = io.BytesIO()
    savemat(buf, data, do_compression=True, oned_as="column")
    atomic_write_bytes(Path(out), buf.getvalue())
    return Path(out)


# ---- the reference-player FMU ----

def _default_experiment(kept: Kept, fmi_version: int):
    """The player's DefaultExperiment spans the reference, at its step."""
    return editor(fmi_version, f"{PLAYER} modelDescription.xml", fixed_step=kept.step,
                  experiment={"startTime": kept.t[0], "stopTime": kept.t[-1], "stepSize": kept.step})


def player_fmu(kept: Kept, out: Path, fmi_version: int = 2, edit=None) -> Path:
    """The built ReferencePlayer FMU with this reference as its table (resources/reference.csv)
    and a DefaultExperiment that spans it; edit: a further change to its modelDescription.xml."""
    fmubuild.build_all(log=lambda *_: None)
    template = fmubuild.fmu_path(PLAYER, fmi_version)
    experiment = _default_experiment(kept, fmi_version)
    return fmubuild.repack(template, out, {TABLE: csv_text(kept).encode()},
                           experiment if edit is None else (lambda xml: edit(experiment(xml))))


def default_out(kept: Kept, suffix: str) -> Path:
    axis = f"_{kept.axis}" if kept.axis else ""
    return kept.run_dir / "export" / f"{safe_name(kept.method)}{axis}_iter_{kept.iteration:03d}{suffix}"


def export_reference(run_dir, fmt: str, out=None, iteration: int | None = None, method: str | None = None,
                     fmi_version: int = 2, axis: str | None = None) -> Path:
    """Write the reference as fmt = "csv", "mat" or "fmu"; returns the file written.
    Default out: RUN_DIR/export/<method>_iter_NNN.{csv,mat} or _fmi<V>.fmu."""
    if fmt not in REFERENCE_FORMATS:
        raise ExportError(f"reference format {fmt!r}: expected one of {', '.join(REFERENCE_FORMATS)}")
    kept = load_reference(run_dir, iteration, method, axis)
    suffix = {"csv": ".csv", "mat": ".mat", "fmu": f"_fmi{fmi_version}.fmu"}[fmt]
    out = Path(out) if out else default_out(kept, suffix)
    if fmt == "csv":
        return write_csv(kept, out)
    if fmt == "mat":
        return write_mat(kept, out)
    return player_fmu(kept, out, fmi_version)
