"""A run's learning method as one self-contained C FMU (fmus/ReferenceLearner): the bundled
learner with the run's task x_d and the method's starting reference (its iteration-1 x_r:
x_d for an online method from x_r = x_d, the DNN's x_r_off for a Hybrid method) in
resources/x_d.csv and resources/x_init.csv, and the method's learner settings (sample time,
period, the scenario's learner_options) as the parameters' start values.

The exported FMU learns in um (scale = 1): its x, x_d and x_r are declared in um, as the
master's signals are. A stage in other units is connected through a unit conversion (the
SSP system of reflearn.export.system does it with a LinearTransformation on each
connection), or the learner is exported in the plant's unit (`--plant-units`: the tables in
that unit and `scale` to match; setting `scale` alone in the host leaves the tables in um).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import registry
from ..continuous import return_samples
from ..fmi import build as fmubuild
from ..fmi.description import DescriptionError, editor
from ..learn.fmu_learner import METHODS, table_bytes
from ..per_axis import axis_options
from ..results import safe_name
from ..scenario import MethodSpec, Scenario
from ..run_folder import Kept, load_reference, read_run_metrics, read_scenario
from .reference import ExportError

LEARNER = "ReferenceLearner"
X_D_TABLE, X_INIT_TABLE = "x_d.csv", "x_init.csv"   # the learner's tables under resources/
POSITION_UNIT = "um"



@dataclass
class LearnerTask:
    """What goes into the exported learner: the task, the starting reference, the settings."""
    start: Kept                  # the method's iteration 1 (x_r: the starting reference)
    x_d: np.ndarray              # [um]
    parameters: dict             # FMU parameter name -> value
    iterations: int              # repetitions the run made of this method
    unit: str = "um"             # the unit of the FMU's x, x_d, x_r and tables
    per_um: float = 1.0          # that unit per um (1e-6 for m): the FMU's `scale` is 1 / per_um

    @property
    def cycle(self) -> int:
        """Samples from one repetition's start to the next: the task and the gap (a continuous run's return move)."""
        return len(self.start.t) + int(self.parameters.get("gap", 0))

    def in_unit(self, unit: str, per_um: float) -> "LearnerTask":
        """The same task with the FMU's signals in a stage's own unit (e.g. m): no unit
        conversion is then needed on the connections, which fmpy's SSP runner ignores."""
        return LearnerTask(self.start, self.x_d, {**self.parameters, "scale": 1.0 / per_um}, self.iterations,
                           unit, per_um)


def learner_parameters(method: MethodSpec, step: float, period: int) -> dict:
    """The FMU parameters equivalent to a scenario method's learner (as scenario.json has it)."""
    kind, opts = method.learner, dict(method.learner_options)
    params = {"Ts": float(step), "period": int(period), "gap": 0, "scale": 1.0}
    if kind == "fmu":                 # learner_options are the FMU's own parameters already
        if opts.get("method") is not None and isinstance(opts["method"], str):
            if opts["method"] not in METHODS:
                raise ExportError(f"method {method.name!r}: learner FMU method {opts['method']!r} unknown")
            opts["method"] = METHODS[opts["method"]]
        return {**params, "method": 0, **opts}
    entry = registry.LEARNERS.get(kind)
    if entry is None or entry.fmu_method is None:
        raise ExportError(f"method {method.name!r} has learner {kind!r}: only {', '.join(registry.fmu_learners())} "
                          "have a learner FMU form")
    table = entry.fmu_parameters()        # learner option -> FMU parameter (registry.LearnerEntry)
    params["method"] = METHODS[entry.fmu_method]
    for name, value in opts.items():
        if name not in table:
            raise ExportError(f"method {method.name!r}: learner option {name!r} has no learner FMU parameter "
                              f"(known: {', '.join(table)})")
        if value is None:
            if name == "Q":
                value = 0.0           # the FMU's "from gain"
            else:
                continue
        params[table[name]] = value
    return params


def _methods_with_learner(scenario: Scenario) -> dict[str, MethodSpec]:
    return {m.name: m for m in scenario.methods if m.learner in registry.fmu_learners()}


def learner_task(run_dir, method: str | None = None, axis: str | None = None) -> LearnerTask:
    """The learning method of a finished run (default: the one with a learner and the lowest
    kept e_rms), read as data: iteration 1's x_r and x_d, the settings from scenario.json."""
    run_dir = Path(run_dir)
    scenario = read_scenario(run_dir)
    learners = _methods_with_learner(scenario)
    if method is None:
        metrics = read_run_metrics(run_dir)
        done = {n: e for n, e in metrics.methods.items() if n in learners and e.final_iteration and e.iterations}
        if not done:
            raise ExportError(f"{run_dir / 'scenario.json'}: no method with an online learner of a learner FMU form "
                              f"({', '.join(registry.fmu_learners())}) finished an iteration")
        method = min(done, key=lambda n: done[n].kept().e_rms)
    elif method not in learners:
        names = {m.name for m in scenario.methods}
        if method not in names:
            raise ExportError(f"{run_dir / 'scenario.json'}: no method {method!r} (methods: {', '.join(sorted(names))})")
        raise ExportError(f"{run_dir / 'scenario.json'}: method {method!r} has no online learner "
                          f"(learner = {scenario.method(method).learner!r})")
    start = load_reference(run_dir, 1, method, axis)
    if start.x_d is None:
        raise ExportError(f"{start.source}: no column 'x_d' (the task the learner repeats)")
    spec = learners[method]
    if start.axis:          # a scan's axis: its own state_file (per_axis.axis_options, as the run's learners)
        spec = dataclasses.replace(spec, learner_options=axis_options(spec.learner_options, start.axis))
    params = learner_parameters(spec, start.step, len(start.t))
    if not scenario.run.reset:      # a continuous run's return move between repetitions: the FMU's gap
        if scenario.run.cycles != 1 or scenario.run.settle_cycles:
            raise ExportError(f"{run_dir / 'scenario.json'}: run.cycles = {scenario.run.cycles}, run.settle_cycles = "
                              f"{scenario.run.settle_cycles}: the learner FMU learns after every repetition, not from "
                              "the mean of several cycles")
        params["gap"] = return_samples(scenario.run.return_time, start.step)
    if params.get("method") == 2 and np.any(start.u_ff != 0):
        raise ExportError(f"{start.source}: the learner FMU's u_ff form starts from u_ff = 0")
    iterations = len(read_run_metrics(run_dir).methods[method].iterations)
    return LearnerTask(start, np.asarray(start.x_d, float), params, iterations)


def _description_editor(parameters: dict, fmi_version: int, stop_time: float, model_description: str,
                        unit: str = POSITION_UNIT, unit_factor: float = 1e-6):
    """modelDescription.xml edited as XML (fmi.description): parameter start values, the position
    unit (`unit`, `unit_factor` metres), the DefaultExperiment (and FMI 3's fixedInternalStepSize)."""
    step = float(parameters["Ts"])
    edit = editor(fmi_version, model_description, starts=parameters, causality="parameter",
                  units={n: unit for n in ("x", "x_d", "x_r", "e_rms_last")}, unit_defs={unit: unit_factor},
                  experiment={"startTime": 0.0, "stopTime": stop_time, "stepSize": step}, fixed_step=step)

    def checked(xml: str) -> str:
        try:
            return edit(xml)
        except DescriptionError as e:
            raise ExportError(str(e)) from None
    return checked


def default_learner_out(task: LearnerTask, fmi_version: int) -> Path:
    axis = f"_{task.start.axis}" if task.start.axis else ""
    return task.start.run_dir / "export" / f"{safe_name(task.start.method)}{axis}_learner_fmi{fmi_version}.fmu"


def export_learner(run_dir, out=None, method: str | None = None, fmi_version: int = 2,
                   repetitions: int | None = None, axis: str | None = None, plant_units: bool = False) -> Path:
    """The run's learning method as the ReferenceLearner FMU (FMI 2.0 or 3.0 co-simulation):
    resources/x_d.csv and x_init.csv (um; with `plant_units`, in the unit the run's plant declares for
    x_r and x, e.g. m, with `scale` to match), the learner settings as start values, the
    DefaultExperiment over `repetitions` (default: the run's iterations of the method)
    repetitions of the task. Default out: RUN_DIR/export/<method>_learner_fmi<V>.fmu."""
    if fmi_version not in (2, 3):
        raise ExportError(f"FMI version {fmi_version!r}: expected 2 or 3")
    task = learner_task(run_dir, method, axis)
    if plant_units:
        from .system import learner_in_plant_units     # deferred: system builds on this module
        task = learner_in_plant_units(task)
    return write_learner(task, out or default_learner_out(task, fmi_version), fmi_version, repetitions)


def write_learner(task: LearnerTask, out, fmi_version: int = 2, repetitions: int | None = None) -> Path:
    fmubuild.build_all(log=lambda *_: None)
    template = fmubuild.fmu_path(LEARNER, fmi_version)
    t = task.start.t - task.start.t[0]
    n = task.cycle * (repetitions or task.iterations)
    k = task.per_um
    tables = {X_D_TABLE: table_bytes(t, task.x_d * k, "x_d"), X_INIT_TABLE: table_bytes(t, task.start.x_r * k, "x_init")}
    edit = _description_editor(task.parameters, fmi_version, n * task.start.step, f"{template.name}/modelDescription.xml",
                               task.unit, 1e-6 / k)
    return fmubuild.repack(template, Path(out), tables, edit)
