"""Builds a scenario's parts from its resolved sections: the plant, the desired trajectory, each
method's generator and learner, and the DNN models a scenario needs (`reflearn train`)."""
from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

from .dnn.generator import DnnGenerator, ForwardDnnGenerator
from .dnn.store import StoredModel, ensure_axis_models, ensure_model
from .fmi import build as fmubuild
from .fmi.component import FmuComponent, FmuError, VariableMap
from .fmi.isolation import IsolatedFmu
from .ident.coupled import FILE as COUPLED_FILE, CoupledModel, identify_coupled
from .ident.experiment import identify_plant
from .ident.inverse import LinearInverseGenerator
from .learn.fmu_learner import FmuLearner
from .learn.ilc import IlcLearner
from .learn.ilc_cross import CrossAxisIlcLearner
from .learn.ilc_constrained import ConstrainedIlcLearner
from .learn.ilc_filtered import FilteredIlcLearner
from .learn.ilc_norm_optimal import NormOptimalIlcLearner
from .learn.rbfnn import RbfnnLearner
from .results import read_signals
from .axes import SINGLE, Axes
from .per_axis import PerAxisGenerator, PerAxisLearner, axis_options
from .roles import FmuGenerator, Generator, IdentityGenerator, Learner, NoLearner, Plant
from . import scans
from .scenario import (BUNDLED, MAX_CSV_BYTES, MAX_SAMPLES, MIN_SAMPLES, SCAN_KINDS, MethodSpec, PlantSpec, Scenario,
                       ScenarioError, TrajectorySpec, scan_name)
from .trajectories import NurbsSpec, random_nurbs, resampled


def resolve_fmu(spec: str, fmi_version: int = 2) -> Path:
    if spec.startswith("bundled:"):
        if not BUNDLED.fullmatch(spec):
            raise FmuError(f"{spec!r}: a bundled FMU is named by a bare name (bundled:NAME)")
        return fmubuild.bundled_fmu(spec.split(":", 1)[1], fmi_version)
    return Path(spec)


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
    try:
        if isolate:
            return IsolatedFmu(path, VariableMap(names, scales), params, step=plant.step or None, **signals,
                               **_child_limits(plant))
        return FmuComponent(path, VariableMap(names, scales), params, step=plant.step or None, **signals)
    except FmuError as e:
        raise ScenarioError(file, "plant", str(e)) from None


def _child_limits(plant: PlantSpec) -> dict:
    """The watchdog and memory limit of an isolated FMU, from [plant]."""
    return dict(step_timeout=plant.step_timeout, iteration_timeout=plant.iteration_timeout,
                memory_limit=plant.memory_limit * 1024 ** 2)


def generator_fmu(method: MethodSpec, step: float, plant: PlantSpec | None, file) -> FmuGenerator:
    """The method's generator FMU, someone else's code: in a child process, as an isolated plant, with
    [plant]'s watchdog and memory limit (their defaults where there is no plant: a real stage)."""
    limits = _child_limits(plant if plant is not None else PlantSpec())
    try:
        comp = IsolatedFmu(method.generator_fmu, inputs=("x_d",), outputs=("x_r",), required=("x_d", "x_r"),
                           step=step, role="generator", **limits)
    except FmuError as e:
        raise ScenarioError(file, "method.generator_fmu", f"method {method.name}: {e}") from None
    return FmuGenerator(comp)


def open_loop_plant(resolved: Scenario, plant: Plant, file="<scenario>") -> Plant:
    """The same stage with its servo off (dnn.open_loop_parameters): the Forward-DNN's data."""
    return make_plant(resolved.plant, {**plant.parameters, **resolved.dnn.open_loop_parameters}, file, resolved.axes)


def make_trajectory(traj: TrajectorySpec, step: float, file="<scenario>") -> tuple[np.ndarray, np.ndarray]:
    """x_d on the plant's sample grid: a NURBS curve, a checked CSV table (trajectories.resampled), or a
    scan of two axes ((N, 2), reflearn.scans, checked against its limits)."""
    if traj.kind in SCAN_KINDS:
        tuples = lambda table: {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()}
        params = tuples({k: v for k, v in traj.scan.items() if k not in ("limits", "rest_position")})
        try:
            limits = scans.ScanLimits(**tuples(traj.scan.get("limits", {})))
            t, xy = scans.scan(scan_name(traj.kind), limits, tuple(traj.scan.get("rest_position", (0.0, 0.0))),
                               sample_time=step, **params)
        except (ValueError, TypeError) as e:
            raise ScenarioError(file, "trajectory.scan", str(e)) from None
        if not MIN_SAMPLES <= len(t) <= MAX_SAMPLES:
            raise ScenarioError(file, "trajectory.scan", f"{len(t)} samples at {step:g} s, expected {MIN_SAMPLES} "
                                f"to {MAX_SAMPLES}")
        return t, xy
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
        if not path.is_file() or path.stat().st_size > MAX_CSV_BYTES:
            raise ValueError(f"not a regular file of at most {MAX_CSV_BYTES} bytes")
        with warnings.catch_warnings():
            warnings.simplefilter("error")          # an empty or ragged file: a message, not a warning
            data = read_signals(path)
        if "time" not in data or "x_d" not in data:
            raise ValueError("needs columns 'time' and 'x_d'")
        return resampled(data["time"], data["x_d"], step, MIN_SAMPLES, MAX_SAMPLES)
    except (OSError, ValueError, UnicodeDecodeError, Warning) as e:
        raise ScenarioError(file, "trajectory.file", f"{path}: {e}") from None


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


def make_generator(method: MethodSpec, resolved: Scenario, plant: Plant, file) -> tuple[Generator, StoredModel | None]:
    """The method's generator, and the model it uses (None for one without a model)."""
    kind = method.generator
    if kind == "identity":          # works on the (N, axes) arrays of a scan as they are
        return IdentityGenerator(), None
    if kind == "dnn" and resolved.axes.multi:
        folder, stored = ensure_axis_models(resolved, method, plant, resolved.axes)
        return PerAxisGenerator(resolved.axes, [DnnGenerator(m.path) for m in stored]), folder
    if kind == "dnn":
        stored = ensure_model(resolved, method, plant)
        return DnnGenerator(stored.path), stored
    if kind == "forward_dnn":
        stored = ensure_model(resolved, method, open_loop_plant(resolved, plant, file), kind="forward")
        return ForwardDnnGenerator(stored.path), stored
    if kind == "linear_inverse":
        try:
            model = ensure_identified(method.model, resolved, plant)
            return LinearInverseGenerator(model, **method.generator_options), None
        except (OSError, ValueError, TypeError) as e:
            raise ScenarioError(file, "method.model", f"method {method.name}: {e} (an x_r model of "
                                "`reflearn identify`)") from None
    if kind == "fmu":
        return generator_fmu(method, plant.step, resolved.plant, file), None
    raise ScenarioError(file, "method.generator", f"unknown generator {kind!r}")


MODEL_LEARNERS = ("ilc_filtered", "ilc_norm_optimal", "ilc_constrained")     # learners that read an identified model
LEARNERS = {"rbfnn": lambda step, **o: RbfnnLearner(sample_time=step, **o),
            "ilc_uff": lambda step, **o: IlcLearner(target="u_ff", sample_time=step, **o),
            "ilc_reference": lambda step, **o: IlcLearner(target="x_r", sample_time=step, **o),
            "ilc_filtered": lambda step, **o: FilteredIlcLearner(sample_time=step, **o),
            "ilc_norm_optimal": lambda step, **o: NormOptimalIlcLearner(sample_time=step, **o),
            "ilc_constrained": lambda step, **o: ConstrainedIlcLearner(sample_time=step, **o)}


def make_learner(method: MethodSpec, step: float, file, axes: Axes = SINGLE) -> Learner:
    """The method's learner: one per axis for a scan (PerAxisLearner), or the one across its axes (ilc_cross)."""
    kind = method.learner
    if kind == "none":              # keeps (N, axes) commands as they are
        return NoLearner()
    if kind == "ilc_cross":
        try:
            return CrossAxisIlcLearner(step, **method.learner_options)
        except (TypeError, ValueError, OSError, KeyError) as e:
            raise ScenarioError(file, "method.learner_options", f"method {method.name}: {e}") from None
    if axes.multi and kind in MODEL_LEARNERS:      # each axis with its own channel of the coupled model
        try:
            diagonal = CoupledModel.load(method.learner_options["model"]).diagonal()
        except (KeyError, TypeError, ValueError, OSError) as e:
            raise ScenarioError(file, "method.learner_options.model", f"method {method.name}: on a scan, the "
                                f"folder of an identified coupled model (ident.coupled): {e}") from None
        return PerAxisLearner(axes, [_axis_learner(replace(method, learner_options={**method.learner_options,
                                                                                    "model": m}), step, file)
                                     for m in diagonal])
    if axes.multi:
        return PerAxisLearner(axes, [_axis_learner(replace(method, learner_options=axis_options(
            method.learner_options, a)), step, file) for a in axes.names])
    return _axis_learner(method, step, file)


def _axis_learner(method: MethodSpec, step: float, file) -> Learner:
    kind, opts = method.learner, dict(method.learner_options)
    if kind == "fmu":         # the C learner FMU, the same code a Simulink or libcosim host runs
        try:
            return FmuLearner(resolve_fmu(method.learner_fmu), step, **opts)
        except (KeyError, ValueError, OSError) as e:
            raise ScenarioError(file, "method.learner_fmu", f"method {method.name}: {e}") from None
    if kind not in LEARNERS:
        raise ScenarioError(file, "method.learner", f"unknown learner {kind!r}")
    try:
        return LEARNERS[kind](step, **opts)
    except (TypeError, ValueError, OSError) as e:
        raise ScenarioError(file, "method.learner_options", f"method {method.name}: {e}") from None


def train_models(resolved: Scenario, force=False, file="<scenario>") -> list[tuple[str, Path]]:
    """Train (or find) every DNN the scenario's methods use: [(kind, model folder)], kind
    "inverse" (generator = "dnn") or "forward" (generator = "forward_dnn")."""
    out = []
    plant = make_plant(resolved.plant, file=file, axes=resolved.axes)
    for method in resolved.methods:
        if method.generator not in ("dnn", "forward_dnn"):
            continue
        p = make_plant(resolved.plant, method.parameters, file, resolved.axes) if method.parameters else plant
        if method.generator == "dnn":
            if resolved.axes.multi:
                out.append(("inverse per axis", ensure_axis_models(resolved, method, p, resolved.axes, force=force)[0].path))
            else:
                out.append(("inverse", ensure_model(resolved, method, p, force=force).path))
        else:
            fwd = open_loop_plant(resolved, p, file)
            out.append(("forward", ensure_model(resolved, method, fwd, force=force, kind="forward").path))
    return out
