"""Builds a scenario's parts from its resolved sections: the plant, the desired trajectory, each
method's generator and learner, and the DNN models a scenario needs (`reflearn train`)."""
from __future__ import annotations

import sys
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from .dnn.family import BAND_PER_BANDWIDTH, Family, default_speed, history_lags
from .dnn.generator import DnnGenerator, ForwardDnnGenerator
from .dnn.store import StoredModel, ensure_axis_models, ensure_model, key_digest, plant_identity
from .fmi import build as fmubuild
from .fmi.component import FmuComponent, FmuError, VariableMap
from .fmi.isolation import IsolatedFmu
from .ident.coupled import FILE as COUPLED_FILE, CoupledModel, identify_coupled
from .ident.experiment import identify_plant
from .ident.inverse import LinearInverseGenerator
from .ident.model import load_model
from .learn.fmu_learner import IsolatedLearner
from .results import read_given_signals
from .axes import SINGLE, Axes
from .per_axis import PerAxisGenerator, PerAxisLearner, axis_options
from .roles import FmuGenerator, Generator, IdentityGenerator, Learner, NoLearner, Plant
from . import profile, registry, scans
from .profile import PlantProfile
from . import waves
from .scenario import (BUNDLED, DNN_OPTIONS, MAX_CSV_BYTES, MAX_SAMPLES, MIN_SAMPLES, SCAN_KINDS, MethodSpec,
                       PlantSpec, Scenario, ScenarioError, TrajectorySpec, scan_name)
from .trajectories import NurbsSpec, random_nurbs, resampled


def resolve_fmu(spec: str, fmi_version: int = 2) -> Path:
    if spec.startswith("bundled:"):
        if not BUNDLED.fullmatch(spec):
            raise FmuError(f"{spec!r}: a bundled FMU is named by a bare name (bundled:NAME)")
        return fmubuild.bundled_fmu(spec.split(":", 1)[1], fmi_version)
    return Path(spec)


def run_fmus(resolved: Scenario, file="<scenario>") -> dict[str, Path]:
    """The generator and learner FMUs the scenario's methods name, by role ("generator of M", "learner of M"),
    resolved (bundled:NAME too); a missing one is a ScenarioError naming its key."""
    out = {}
    for m in resolved.methods:
        for role, used, spec in (("generator", m.generator == registry.FMU_GENERATOR, m.generator_fmu),
                                 ("learner", m.learner == registry.FMU_LEARNER, m.learner_fmu)):
            if not used:
                continue
            try:
                path = resolve_fmu(spec)
            except FmuError as e:
                raise ScenarioError(file, f"method.{role}_fmu", f"method {m.name}: {e}") from None
            if not path.is_file():
                raise ScenarioError(file, f"method.{role}_fmu", f"method {m.name}: {path}: no such file")
            out[f"{role} of {m.name}"] = path
    return out


def make_plant(plant: PlantSpec | None, extra_parameters: dict | None = None, file="<scenario>",
               axes: Axes = SINGLE) -> Plant:
    """The scenario's plant FMU with its map and parameters, connected for `axes` (each axis's reference
    and measured position required, feedforward and disturbance where the FMU has them); in a child process
    (IsolatedFmu) when plant.isolate says so ("auto": every FMU that is not bundled). A run reads the
    measured and the noise-free positions only: each output read every step costs about a fifth of the
    loop (`reflearn bench`), and the amplifier voltage u is never used."""
    if plant is None:
        raise ScenarioError(file, "plant", "this scenario drives a real stage through [trial] and names no plant "
                            "FMU: use `reflearn trial`, or add a [plant] section to simulate the stage")
    names = {sig: e.name for sig, e in plant.map.items()}
    scales = {sig: e.scale for sig, e in plant.map.items() if e.scale is not None}
    params = {**plant.parameters, **(extra_parameters or {})}
    path = resolve_fmu(plant.fmu, plant.fmi_version)
    isolate = plant.isolate == "on" or (plant.isolate == "auto" and not plant.fmu.startswith("bundled:"))
    signals = dict(inputs=axes.inputs(), outputs=axes.run_outputs(), required=axes.required())
    conventions = plant_profile(plant, path, file, axes)
    if not set(axes.names) <= set(conventions.axes):
        raise ScenarioError(file, "trajectory.kind", f"{path.name} moves axis {', '.join(conventions.axes)} (its "
                            f"profile); this trajectory ({', '.join(axes.names)}) needs axes it does not have "
                            "(a stage with other axes: [plant.profile] axes)")
    try:
        if isolate:
            comp = IsolatedFmu(path, VariableMap(names, scales), params, step=plant.step or None, **signals,
                               **_child_limits(plant))
        else:
            comp = FmuComponent(path, VariableMap(names, scales), params, step=plant.step or None, **signals)
    except FmuError as e:
        raise ScenarioError(file, "plant", str(e)) from None
    comp.profile = conventions
    return comp


def plant_profile(plant: PlantSpec, path: Path, file="<scenario>", axes: Axes | None = None) -> PlantProfile:
    """The plant's profile (reflearn.profile): the one its FMU carries (a bundled FMU's), with the scenario's
    [plant.profile] keys in place of its own; for an FMU that carries none, a profile of defaults (the run's
    `axes`, no noise parameters, no limits) under the scenario's keys."""
    try:
        carried = profile.read(path) or PlantProfile(axes=axes.names if axes else ("x",))
        return carried.merged(plant.profile, "[plant.profile]") if plant.profile else carried
    except profile.ProfileError as e:
        raise ScenarioError(file, "plant.profile", str(e)) from None


def _child_limits(plant: PlantSpec) -> dict:
    """The watchdog and memory limit of an isolated FMU, from [plant]."""
    return dict(step_timeout=plant.step_timeout, iteration_timeout=plant.iteration_timeout,
                memory_limit=plant.memory_limit * 1024 ** 2)


def generator_fmu(method: MethodSpec, step: float, plant: PlantSpec | None, file) -> FmuGenerator:
    """The method's generator FMU, someone else's code: in a child process, as an isolated plant, with
    [plant]'s watchdog and memory limit (their defaults where there is no plant: a real stage)."""
    limits = _child_limits(plant if plant is not None else PlantSpec())
    try:
        comp = IsolatedFmu(resolve_fmu(method.generator_fmu), inputs=("x_d",), outputs=("x_r",),
                           required=("x_d", "x_r"), step=step, role="generator", **limits)
    except FmuError as e:
        raise ScenarioError(file, "method.generator_fmu", f"method {method.name}: {e}") from None
    return FmuGenerator(comp)


def open_loop_plant(resolved: Scenario, plant: Plant, file="<scenario>") -> Plant:
    """The same stage with its servo off (dnn.open_loop_parameters, or its profile's): the Forward-DNN's data."""
    servo_off = resolved.dnn.open_loop_parameters or plant.profile.open_loop_parameters
    if not servo_off:
        raise ScenarioError(file, "dnn.open_loop_parameters", f"{plant.path.name}: its profile names no parameters "
                            "that switch the servo off: give them here (or in [plant.profile] open_loop_parameters)")
    return make_plant(resolved.plant, {**plant.parameters, **servo_off}, file, resolved.axes)


def _wave_trajectory(traj: TrajectorySpec, step: float, file) -> tuple[np.ndarray, np.ndarray]:
    """(t, x_d) of a periodic task (reflearn.waves); a bad parameter is a ScenarioError naming its key."""
    try:
        task = waves.wave(traj.kind, traj.wave, step)
    except waves.WaveError as e:
        raise ScenarioError(file, f"trajectory.wave.{e.param}", e.message) from None
    if not MIN_SAMPLES <= len(task.t) <= MAX_SAMPLES:
        raise ScenarioError(file, "trajectory.wave", f"{len(task.t)} samples at {step:g} s, expected "
                            f"{MIN_SAMPLES} to {MAX_SAMPLES} (periods, duration, rest)")
    return task.t, task.x


def make_trajectory(traj: TrajectorySpec, step: float, file="<scenario>",
                    conventions: PlantProfile | None = None) -> tuple[np.ndarray, np.ndarray]:
    """x_d on the plant's sample grid: a NURBS curve, a checked CSV table (trajectories.resampled), a
    periodic task of one axis (reflearn.waves, from and to rest at trajectory.wave.rest_position), or a
    scan of two axes ((N, 2), reflearn.scans, checked against the stage's limits: trajectory.scan.limits
    over those of the plant's profile, `conventions`)."""
    if traj.kind in SCAN_KINDS:
        tuples = lambda table: {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()}
        params = tuples({k: v for k, v in traj.scan.items() if k not in ("limits", "rest_position")})
        conventions = conventions or PlantProfile(axes=("x", "y"))
        limits = {**conventions.limits, **tuples(traj.scan.get("limits", {}))}
        missing = [f.name for f in fields(scans.ScanLimits) if f.name not in limits]
        if missing:
            raise ScenarioError(file, "trajectory.scan.limits", f"the stage's {', '.join(missing)} are unknown: its "
                                "plant profile gives none; give them here (stroke_x, stroke_y [um], max_speed "
                                "[um/s], max_accel [um/s2]) or in [plant.profile] limits")
        rest = traj.scan.get("rest_position", conventions.rest_position or (0.0, 0.0))
        try:
            t, xy = scans.scan(scan_name(traj.kind), scans.ScanLimits(**limits), tuple(rest),
                               sample_time=step, **params)
        except (ValueError, TypeError) as e:
            raise ScenarioError(file, "trajectory.scan", str(e)) from None
        if not MIN_SAMPLES <= len(t) <= MAX_SAMPLES:
            raise ScenarioError(file, "trajectory.scan", f"{len(t)} samples at {step:g} s, expected {MIN_SAMPLES} "
                                f"to {MAX_SAMPLES}")
        return t, xy
    if traj.kind in waves.KINDS:
        return _wave_trajectory(traj, step, file)
    if traj.kind == "nurbs":
        n = traj.duration / step
        if not MIN_SAMPLES <= n <= MAX_SAMPLES:
            raise ScenarioError(file, "trajectory.duration", f"{traj.duration:g} s at {step:g} s is {n:.6g} "
                                f"samples, expected {MIN_SAMPLES} to {MAX_SAMPLES}")
        spec = NurbsSpec(seed=traj.seed, duration=traj.duration, sample_time=step, low=traj.low,
                         high=traj.high, max_speed=traj.max_speed, dt_min=traj.dt_min, dt_max=traj.dt_max)
        return random_nurbs(spec)
    path = Path(traj.file)
    try:
        data = read_given_signals(path, MAX_CSV_BYTES, ("time", "x_d"))
        return resampled(data["time"], data["x_d"], step, MIN_SAMPLES, MAX_SAMPLES)
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise ScenarioError(file, "trajectory.file", f"{path}: {e}") from None


AUTO_MODEL = registry.AUTO_MODEL


def identified_model_path(resolved: Scenario, plant: Plant, channel: str = "x_r") -> str:
    """Where the scenario's plant is identified when a method's model is "auto" (or, for a learner that needs
    one or the linear-inverse generator, not given): models/ident-HASH/CHANNEL, HASH of the plant's identity
    and parameters, its sample time, the [identify] keys that differ from their defaults and the trajectory's
    range and speed (identify_plant's excitation), as a DNN is kept per plant (dnn.store)."""
    traj = resolved.trajectory
    key = {**plant_identity(plant.path), "plant_parameters": plant.parameters, "sample_time": plant.step,
           "identify": resolved.identify.changed_dict(), "range": [traj.low, traj.high, traj.max_speed]}
    return str(Path("models") / f"ident-{key_digest(key)}" / channel)


def ensure_identified(model: str, resolved: Scenario, plant: Plant) -> str:
    """`model` (an identified model file, PATH[.npz|.json]); identified first on the scenario's plant
    (with its [identify] options) into PATH's folder when missing, as a missing DNN is trained."""
    path = Path(model).with_suffix("")
    if not path.with_suffix(".json").exists():
        identify_plant(plant, resolved, path.parent)
    return str(path)


def ensure_coupled(model: str, resolved: Scenario, plant: Plant, x_d: np.ndarray) -> None:
    """`model` (the folder of an identified coupled model, ident.coupled), identified first on the scenario's
    plant when missing: its [identify] options, over each axis's range of the scan x_d (N, axes)."""
    if not (Path(model) / COUPLED_FILE).exists():
        identify_coupled(plant, resolved.axes, resolved.identify, list(np.min(x_d, axis=0)),
                         list(np.max(x_d, axis=0)), resolved.trajectory.max_speed, model)


def with_method_dnn(resolved: Scenario, method: MethodSpec) -> Scenario:
    """The scenario with [dnn] family, from_runs and seed as the method's generator_options say (a DNN method's
    own training runs and seed, so that one scenario can set the paper's DNN beside the tasks family's, beside one
    trained on earlier runs too, or the same DNN trained from other seeds; scenario.parse checked them as [dnn]'s
    keys), and the source's run added for a generator that learns from it (registry's learns_source)."""
    opts = method.generator_options
    family = opts.get("family", resolved.dnn.family)
    seed = opts.get("seed", resolved.dnn.seed)
    runs = tuple(opts.get("from_runs", resolved.dnn.from_runs))
    source = opts.get("source")
    if registry.generator(method.generator).learns_source and isinstance(source, str) and Path(source).is_dir():
        runs = (*runs, source)          # what the source's learners converged to, learnt too
    if (family, runs, seed) == (resolved.dnn.family, resolved.dnn.from_runs, resolved.dnn.seed):
        return resolved
    return replace(resolved, dnn=replace(resolved.dnn, family=family, from_runs=runs, seed=seed))


def method_experience(resolved: Scenario, plant: Plant, file="<scenario>", log=None):
    """The pairs of [dnn] from_runs on `plant` (reflearn.experience), None without any; a run that cannot be
    used is one ScenarioError naming the key and the run's file."""
    if not resolved.dnn.from_runs:
        return None
    from .experience import read_experience      # deferred: it reads run folders (run_folder imports this module)
    from .run_folder import RunFolderError
    try:
        return read_experience(resolved.dnn.from_runs, plant, log or (lambda m: print(m, file=sys.stderr)))
    except RunFolderError as e:
        raise ScenarioError(file, "dnn.from_runs", str(e)) from None


def training_family(resolved: Scenario, plant: Plant, file="<scenario>") -> Family | None:
    """[dnn] family = "tasks" resolved on the scenario's plant (None for the paper's NURBS): the band
    (dnn.band, or 3x the -3 dB bandwidth of the plant's identified loop, identified first when missing), the
    stroke (dnn.stroke, or the profile's stroke_x) and the peak speed. A single-axis inverse DNN's runs;
    a scan's per-axis DNNs and the Forward-DNN keep their NURBS."""
    cfg = resolved.dnn
    if cfg.family == "nurbs":
        return None
    stroke = tuple(cfg.stroke) or tuple(plant.profile.limits.get("stroke_x", ())) or (0.0, 100.0)
    if len(stroke) != 2 or not stroke[0] < stroke[1]:
        raise ScenarioError(file, "dnn.stroke", f"expected [low, high] [um] with low < high, got {list(stroke)}")
    band = cfg.band
    if not band:
        model = ensure_identified(identified_model_path(resolved, plant), resolved, plant)
        bandwidth = load_model(model).bandwidth()
        if not np.isfinite(bandwidth):
            raise ScenarioError(file, "dnn.band", f"the loop identified in {model} has no -3 dB bandwidth to draw "
                                "the tasks family's band from: give dnn.band [Hz]")
        band = BAND_PER_BANDWIDTH * bandwidth
    if band >= 0.5 / plant.step:
        raise ScenarioError(file, "dnn.band", f"{band:g} Hz is at or above the Nyquist frequency "
                            f"{0.5 / plant.step:g} Hz of the plant's {plant.step:g} s step")
    rest = float(plant.profile.rest_position[0]) if plant.profile.rest_position else 0.0
    return Family(band, (float(stroke[0]), float(stroke[1])), cfg.speed or default_speed(band, stroke),
                  min(max(rest, stroke[0]), stroke[1]), history=history_lags(plant.step))


@dataclass
class Prepared:
    """What a method needs made before its loop (`prepare`): the method with its identified model's path in
    learner_options.model, the generator's models (a trained DNN's folder, one per axis of a scan, or an
    identified model's path) and the StoredModel metrics.json records (None for a generator without one)."""
    method: MethodSpec
    models: list = field(default_factory=list)
    stored: StoredModel | None = None


def prepare(method: MethodSpec, resolved: Scenario, plant: Plant, x_d=None, file="<scenario>",
            learner: bool = True, generator: bool = True, force: bool = False, log=None) -> Prepared:
    """Make what the method needs before its loop, once, for run, train, trial and sweep alike: the learner's
    identified model (learner; a scan's coupled model over x_d's range) and the generator's trained DNN or
    identified model (generator; force: train again). Nothing is made later by making a generator."""
    opts = method.learner_options
    entry = registry.LEARNERS.get(method.learner)
    # a learner with a prediction may name an identified model for it alone (registry.LearnerEntry.predict)
    predicted = entry is not None and entry.predict is not None and not resolved.axes.multi
    if learner and entry is not None and entry.needs_model and not resolved.axes.multi and \
            opts.get("model", AUTO_MODEL) == AUTO_MODEL:
        opts = {**opts, "model": identified_model_path(resolved, plant, opts.get("target", "x_r"))}
        method = replace(method, learner_options=opts)
    if learner and entry is not None and (entry.needs_model or predicted) and isinstance(opts.get("model"), str):
        if resolved.axes.multi:       # the identified coupled model (per axis: its diagonal channels)
            try:
                ensure_coupled(opts["model"], resolved, plant, x_d)
            except (OSError, ValueError, KeyError) as e:
                raise ScenarioError(file, "method.learner_options.model", f"method {method.name}: "
                                    f"{opts['model']}: {e!s} (the folder of an identified coupled model)") from None
        else:
            method = replace(method, learner_options={**opts, "model": ensure_identified(opts["model"], resolved,
                                                                                         plant)})
    kinds = registry.generator(method.generator).prepared_kinds() if generator else ()
    if "inverse" in kinds and resolved.axes.multi:
        folder, stored = ensure_axis_models(resolved, method, plant, resolved.axes, force=force, log=log)
        return Prepared(method, [m.path for m in stored], folder)
    models, stored = [], None
    for kind in kinds:          # in the entry's order: Prepared.models holds theirs in it
        if kind in ("inverse", "forward"):
            trained_on = plant if kind == "inverse" else open_loop_plant(resolved, plant, file)
            family = experience = None
            dnn_resolved = resolved
            if kind == "inverse":
                dnn_resolved = with_method_dnn(resolved, method)
                family = training_family(dnn_resolved, plant, file)
                experience = method_experience(dnn_resolved, plant, file, log)
            stored = ensure_model(dnn_resolved, method, trained_on, force=force, log=log, kind=kind, family=family,
                                  experience=experience)
            models.append(stored.path)
        elif kind == "identified":
            # method.model names the identified model, unless the generator has a DNN too: it names the DNN then
            model = identified_model_path(resolved, plant) if "inverse" in kinds else method.model
            if model in ("", AUTO_MODEL):
                model = identified_model_path(resolved, plant)
                method = replace(method, model=model)
            try:
                models.append(ensure_identified(model, resolved, plant))
            except (OSError, ValueError, TypeError) as e:
                raise ScenarioError(file, "method.model", f"method {method.name}: {e} (an x_r model of "
                                    "`reflearn identify`)") from None
    return Prepared(method, models, stored)


def make_generator(prepared: Prepared, resolved: Scenario, plant: Plant, file) -> tuple[Generator, StoredModel | None]:
    """The method's generator (reflearn.registry's entry) from what `prepare` made, and the model it uses."""
    method = prepared.method
    if method.generator not in registry.GENERATORS:
        raise ScenarioError(file, "method.generator", f"unknown generator {method.generator!r}")
    return registry.generator(method.generator).build(prepared, resolved, plant, file), prepared.stored


# ---- the generators' makers (registry.GeneratorEntry.make): (prepared, resolved, plant, file) -> generator

def identity_generator(prepared, resolved, plant, file):
    return IdentityGenerator()        # works on the (N, axes) arrays of a scan as they are


def dnn_generator(prepared, resolved, plant, file):
    opts = {k: v for k, v in prepared.method.generator_options.items() if k not in DNN_OPTIONS}  # band (DnnGenerator)
    try:
        if resolved.axes.multi:
            return PerAxisGenerator(resolved.axes, [DnnGenerator(m, **opts) for m in prepared.models])
        return DnnGenerator(prepared.models[0], **opts)
    except (TypeError, ValueError) as e:
        raise ScenarioError(file, "method.generator_options", f"method {prepared.method.name}: {e}") from None


def forward_dnn_generator(prepared, resolved, plant, file):
    return ForwardDnnGenerator(prepared.models[0])


def linear_inverse_generator(prepared, resolved, plant, file):
    method = prepared.method
    try:
        return LinearInverseGenerator(prepared.models[0], **method.generator_options)
    except (OSError, ValueError, TypeError) as e:
        raise ScenarioError(file, "method.model", f"method {method.name}: {e} (an x_r model of "
                            "`reflearn identify`)") from None


def fmu_generator(prepared, resolved, plant, file):
    return generator_fmu(prepared.method, plant.step, resolved.plant, file)


def make_learner(method: MethodSpec, step: float, file, axes: Axes = SINGLE,
                 plant: PlantSpec | None = None) -> Learner:
    """The method's learner (reflearn.registry's entry): one per axis for a scan (PerAxisLearner), or the
    one across its axes. `plant`: the [plant] whose watchdog and memory limit a learner FMU runs under."""
    kind = method.learner
    if kind == registry.NO_LEARNER:              # keeps (N, axes) commands as they are
        return NoLearner()
    entry = registry.LEARNERS.get(kind)
    if entry is not None and entry.axes == "across":
        return _made(entry, method, step, file, (KeyError, OSError))
    if axes.multi and entry is not None and entry.needs_model:     # each axis with its own channel of the coupled model
        try:
            diagonal = CoupledModel.load(method.learner_options["model"]).diagonal()
        except (KeyError, TypeError, ValueError, OSError) as e:
            raise ScenarioError(file, "method.learner_options.model", f"method {method.name}: on a scan, the "
                                f"folder of an identified coupled model (ident.coupled): {e}") from None
        return PerAxisLearner(axes, [_axis_learner(replace(method, learner_options={**method.learner_options,
                                                                                    "model": m}), step, file, plant)
                                     for m in diagonal])
    if axes.multi:
        return PerAxisLearner(axes, [_axis_learner(replace(method, learner_options=axis_options(
            method.learner_options, a)), step, file, plant) for a in axes.names])
    return _axis_learner(method, step, file, plant)


def _axis_learner(method: MethodSpec, step: float, file, plant: PlantSpec | None) -> Learner:
    kind, opts = method.learner, dict(method.learner_options)
    if kind == registry.FMU_LEARNER:     # the C learner FMU, the same code a Simulink or libcosim host runs: someone
        try:                             # else's code, in a child process with [plant]'s watchdog, as a generator FMU
            return IsolatedLearner(resolve_fmu(method.learner_fmu), step,
                                   limits=_child_limits(plant if plant is not None else PlantSpec()), **opts)
        except (KeyError, ValueError, OSError) as e:
            raise ScenarioError(file, "method.learner_fmu", f"method {method.name}: {e}") from None
    if kind not in registry.LEARNERS:
        raise ScenarioError(file, "method.learner", f"unknown learner {kind!r}")
    return _made(registry.learner(kind), method, step, file)


def _made(entry, method: MethodSpec, step: float, file, also: tuple = ()) -> Learner:
    """entry.make with the method's options; a bad option is one ScenarioError naming the key."""
    for name, value in method.learner_options.items():
        if isinstance(value, float) and not np.isfinite(value):     # TOML's nan and inf
            raise ScenarioError(file, f"method.learner_options.{name}", f"method {method.name}: {value} is not a "
                                "finite number")
    try:
        return entry.make(step, **method.learner_options)
    except (TypeError, ValueError, OSError, *also) as e:
        raise ScenarioError(file, "method.learner_options", f"method {method.name}: {e}") from None


def train_models(resolved: Scenario, force=False, file="<scenario>") -> list[tuple[str, Path]]:
    """Train (or find) every DNN the scenario's methods use: [(kind, model folder)], kind
    "inverse" (generator = "dnn"), "inverse per axis" (on a scan) or "forward" (generator = "forward_dnn")."""
    out = []
    plant = make_plant(resolved.plant, file=file, axes=resolved.axes)
    for method in resolved.methods:
        kind = next((k for k in registry.generator(method.generator).prepared_kinds() if k in ("inverse", "forward")),
                    None)
        if kind is None:
            continue
        p = make_plant(resolved.plant, method.parameters, file, resolved.axes) if method.parameters else plant
        stored = prepare(method, resolved, p, file=file, learner=False, force=force).stored
        out.append(("inverse per axis" if kind == "inverse" and resolved.axes.multi else kind, stored.path))
    return out
