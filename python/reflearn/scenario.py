"""Scenario files (TOML): what to run, checked against a schema before anything runs.

A scenario is data: it is parsed with tomllib, never evaluated, and names no code to
import. Every key is checked; an unknown key, a missing field or a wrong type gives one
ScenarioError naming the file, the key and what was expected. Paths are resolved
relative to the scenario file. See scenarios/README.md for every key.

`load` / `parse` return a frozen `Scenario`: `.run`, `.plant` (None for a real stage),
`.trajectory`, `.methods` (a tuple, one per [[method]]), `.dnn`, `.identify` and `.trial`
(None without [trial]), each a frozen dataclass whose fields are its section's keys
(RunSpec, PlantSpec, ...; plant.map entries are MapEntry, [trial.recording] a RecordingSpec,
[trial.limits] Limits; the other free-form tables, parameters and options, stay dicts).
Each key is declared once, as a field of its section's dataclass with its schema entry F
in the field's metadata; SCHEMA (what parse checks) and key_table (scenarios/README.md)
are derived from them. A changed scenario is a new object (dataclasses.replace).
`Scenario.to_dict()` is the resolved table that scenario.json holds (the same bytes as when the
scenario was a dict); `Scenario.from_dict` reads it back. `digest` hashes `identity_dict()`, the keys
that differ from their defaults, so that a key added with a default changes no digest.
"""
from __future__ import annotations

import copy
import hashlib
import json
import math
import re
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from . import profile, registry, trajectories
from .axes import SINGLE, XY, Axes, axis_signals


class ScenarioError(ValueError):
    def __init__(self, file, key: str, message: str):
        self.file, self.key = str(file), key
        super().__init__(f"{file}: {key}: {message}")


@dataclass(frozen=True)
class F:
    """One field: its types, default (or required), allowed values, range, description."""
    types: tuple
    default: Any = None
    required: bool = False
    choices: tuple | None = None
    doc: str = ""
    min: float | None = None
    max: float | None = None

    def __post_init__(self):
        if set(self.types) & {int, float} and self.choices is None and (self.min is None or self.max is None):
            raise TypeError(f"schema field {self.doc!r}: a numeric field states its range (min and max)")


NUM = (int, float)
# help texts of the options every command that reads a scenario has
SET_HELP = "override a scenario key with a TOML value, e.g. --set run.iterations=3 (repeatable)"
SCENARIO_HELP = "a scenario file (TOML; keys in scenarios/README.md)"
SEED = dict(min=0, max=2 ** 32 - 1)
BIG = 1e6                  # positions [um], speeds [um/s]: far beyond any stage
MAX_SAMPLES = trajectories.MAX_SAMPLES     # samples of a trajectory
MIN_SAMPLES = 100          # the shortest trajectory the learners take (their zero-phase filters need room)
MAX_CSV_BYTES = 512 * 1024 ** 2
MAX_ITERATIONS = 10_000
MAX_METHODS = 1000         # [[method]] tables of one scenario (each a folder; 60,000 were accepted)
MAX_SCENARIO_BYTES = 1_000_000
BUNDLED = re.compile(r"bundled:[A-Za-z][A-Za-z0-9_]*")
FOLDER_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9 _.,+()-]*")
SCAN_KINDS = ("raster", "lissajous", "spiral", "nurbs_xy")    # trajectories of two axes (reflearn.scans)
DIGEST_SCHEME = 2          # Scenario.digest hashes the keys that differ from their defaults (1: every key)
RESERVED = {"checkpoint", "plots", "export", "state", "recordings"}     # folders of a run folder itself

# ---------------- the schema: one dataclass per section, one field per key ----------------
# Each key is declared once, as a field of its section's dataclass: its Python type (the annotation),
# and in the field's metadata its schema entry F (default, range, choices, doc). SCHEMA, the checks of
# parse, the key table of scenarios/README.md and the objects parse returns all come from these.

TOML_TYPES = {"str": (str,), "int": (int,), "float": NUM, "bool": (bool,), "dict": (dict,), "tuple": (list,)}


def key(default: Any = None, *, required: bool = False, toml: tuple | None = None, **schema):
    """A scenario key as a dataclass field: its F (types from the annotation, or `toml` where the
    resolved value is an object made from a TOML table) in the field's metadata."""
    meta = {"key": dict(default=default, required=required, toml=toml, **schema)}
    if required:
        return field(metadata=meta)
    return field(default_factory=lambda: _frozen(copy.deepcopy(default)), metadata=meta)


def _frozen(value):
    """A TOML list as the tuple a frozen section holds (scenario.json writes it back as a list)."""
    return tuple(value) if isinstance(value, list) else value


def section(cls):
    """A frozen, keyword-only dataclass whose fields are keys; `cls.KEYS` is {key: F}."""
    cls = dataclass(frozen=True, kw_only=True)(cls)
    keys = {}
    for f in fields(cls):
        spec = dict(f.metadata["key"])
        types = spec.pop("toml") or TOML_TYPES[str(f.type).split("[")[0]]
        keys[f.name] = F(types, **spec)
    cls.KEYS = keys
    return cls


class _Spec:
    """to_dict / from_dict of a section: the resolved table, in the schema's key order."""

    def to_dict(self) -> dict:
        return {name: _plain(getattr(self, name)) for name in self.KEYS}

    def changed_dict(self) -> dict:
        """The keys whose value is not their default (required keys always): what a digest hashes, so that
        a key added later with a default leaves the digests of the scenarios made before it as they were."""
        out = {}
        for name, f in self.KEYS.items():
            value = _plain(getattr(self, name))
            if f.required or value != _plain(_frozen(copy.deepcopy(f.default))):
                out[name] = value
        return out

    @classmethod
    def from_dict(cls, table: dict, file="<scenario>", prefix: str = ""):
        """A section from a resolved table (parse's, or scenario.json read back): keys it lacks get
        their defaults (a run folder written before a key existed), keys it has no more are ignored."""
        values = {}
        for name, f in cls.KEYS.items():
            if name in table:
                values[name] = cls._value(name, table[name])
            elif f.required:
                raise ScenarioError(file, f"{prefix}{name}", f"missing (required: {f.doc})")
        return cls(**values)

    @classmethod
    def _value(cls, name: str, value):
        return _frozen(copy.deepcopy(value))


def _plain(value):
    """A section's value as JSON data: tuples as lists, objects as their tables."""
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if hasattr(value, "to_dict"):
        return value.to_dict()
    return value


@dataclass(frozen=True)
class MapEntry:
    """plant.map.SIGNAL: the FMU variable, and value_fmu = value_ours * scale (None: its declared unit)."""
    name: str
    scale: float | None = None

    def to_dict(self) -> dict:
        return {"name": self.name} if self.scale is None else {"name": self.name, "scale": self.scale}


@dataclass(frozen=True)
class RecordedColumn:
    """trial.recording.SIGNAL: a column (or .mat variable), its unit, and the factor to ours."""
    name: str
    unit: str
    scale: float

    def to_dict(self) -> dict:
        return {"name": self.name, "unit": self.unit, "scale": self.scale}


@dataclass(frozen=True)
class RecordingSpec:
    """[trial.recording] resolved: the columns by our signal (x, x_r, u, time), the sample time
    when there is no time column (0 otherwise), and a known trigger offset [s] (None: estimated)."""
    columns: dict[str, RecordedColumn]
    sample_time: float = 0.0
    offset: float | None = None

    def to_dict(self) -> dict:
        return {**{sig: c.to_dict() for sig, c in self.columns.items()}, "sample_time": self.sample_time,
                "offset": self.offset}

    @classmethod
    def from_dict(cls, table: dict) -> RecordingSpec:
        return cls({sig: RecordedColumn(**e) for sig, e in table.items() if sig not in ("sample_time", "offset")},
                   table.get("sample_time", 0.0), table.get("offset"))


@dataclass(frozen=True)
class Limits:
    """[trial.limits]: stroke = (low, high) [um] and max_rate [um/s]."""
    stroke: tuple[float, float]
    max_rate: float

    def to_dict(self) -> dict:
        return {"stroke": list(self.stroke), "max_rate": self.max_rate}


@section
class RunSpec(_Spec):
    name: str = key(required=True, doc="name of the run; the default output folder is results/NAME")
    iterations: int = key(1, doc="iterations N of the same task", min=1, max=MAX_ITERATIONS)
    threshold: float = key(0.0, doc="stop learning when e_rms [um] falls below this (0: never)", min=0, max=BIG)
    out: str = key("", doc="output folder (default results/NAME, relative to the working directory)")
    description: str = key("", doc="free text, shown in the report")
    signals: str = key("csv", choices=("csv", "npz"), doc="per-iteration signal files: CSV (fmpy read_csv) "
                       "or numpy .npz (faster for long trajectories)")
    fresh_noise: bool = key(True, doc="give a plant with a noise-seed parameter (its profile's) a new seed each iteration "
                            "(real sensor noise does not repeat; identical noise would be learnt as if it were signal)")
    reset: bool = key(True, doc="reset the plant before each iteration (the paper's protocol); false: one plant "
                      "instance runs a method's iterations back to back, its state (hysteresis, creep, the "
                      "controller's integrator, the noise stream) carried over as on a real stage")
    return_time: float = key(0.0, doc="reset = false: seconds between iterations in which the reference moves "
                             "from its last value back to its first along a minimum-jerk path (played, not scored; "
                             "the learner FMU's gap); 0: the next iteration follows at once, a periodic task's "
                             "periods back to back", min=0, max=1000)
    cycles: int = key(1, doc="reset = false: each iteration plays its command this many times back to back (a wave "
                      "generator's cycles), and the learner learns from their mean, whose sensor noise falls as "
                      "1 / sqrt(cycles); e_rms is the mean's, e_rms_cycle the last cycle's", min=1, max=1000)
    settle_cycles: int = key(0, doc="reset = false: cycles played before those averaged in each iteration (the "
                             "stage settling into the changed command), not scored", min=0, max=1000)


@section
class PlantSpec(_Spec):
    fmu: str = key("bundled:PiezoStage", doc="bundled:PiezoStage, bundled:VendorStage, or a path to a vendor FMU")
    fmi_version: int = key(2, choices=(2, 3), doc="which bundled FMU to use")
    step: float = key(0.0, doc="communication step [s] (0: the FMU's DefaultExperiment stepSize)", min=0, max=1.0)
    map: dict[str, MapEntry] = key({}, doc="our signal (x_r, x, u_ff, d, x_true, u; for two axes x_r, x, u_ff_x, ..., "
                                   "y_r, y, u_ff_y, d_y, y_true, u_y) -> FMU variable name, or "
                                   "{name, scale} with value_fmu = value_ours * scale; without a scale the declared "
                                   "unit gives it")
    parameters: dict = key({}, doc="FMU parameter name -> value")
    isolate: str = key("auto", choices=("auto", "on", "off"),
                       doc="run the plant FMU in a child process (auto: for every FMU that is not bundled)")
    step_timeout: float = key(10.0, doc="isolated plant: seconds without progress before it counts as hung",
                              min=0.01, max=86400)
    iteration_timeout: float = key(600.0, doc="isolated plant: seconds one iteration may take", min=0.01, max=86400)
    memory_limit: int = key(4096, doc="isolated plant and generator FMUs: MiB of address space for the child",
                            min=256, max=1024 ** 2)
    profile: dict = key({}, doc="the plant's conventions (python/reflearn/profile.py), over those its FMU carries "
                        "(a bundled FMU's): axes, noise_seed_parameter, noise_rms_parameters (per axis), "
                        "open_loop_parameters, limits (stroke_x = [low, high] [um], ..., max_speed [um/s], "
                        "max_accel [um/s2]), rest_position [um per axis]")

    @classmethod
    def _value(cls, name: str, value):
        if name == "map":
            return {sig: MapEntry(e["name"], e.get("scale")) for sig, e in value.items()}
        return super()._value(name, value)


@section
class TrajectorySpec(_Spec):
    kind: str = key("nurbs", choices=registry.Names(lambda: ["nurbs", "csv", *wave_kinds(), *SCAN_KINDS]),
                    doc="random NURBS (Eq. 9), a CSV file, a periodic task of one axis (sine, triangle, sawtooth, "
                        "multisine, chirp; its parameters in trajectory.wave), or a scan of an XY stage (two axes x "
                        "and y: raster, lissajous, spiral, nurbs_xy; its parameters in trajectory.scan)")
    seed: int = key(1000, doc="NURBS seed", **SEED)
    duration: float = key(2.0, doc="NURBS duration [s]", min=0, max=1000)
    low: float = key(0.0, doc="bottom of the range [um]", min=-BIG, max=BIG)
    high: float = key(60.0, doc="top of the range [um]", min=-BIG, max=BIG)
    max_speed: float = key(1500.0, doc="speed limit of the zero-phase filter [um/s]", min=1e-3, max=BIG)
    dt_min: float = key(0.03, doc="shortest control-point spacing [s]", min=1e-3, max=10)
    dt_max: float = key(0.05, doc="longest control-point spacing [s]", min=1e-3, max=10)
    file: str = key("", doc="CSV file with columns time and x_d (kind = 'csv')")
    scan: dict = key({}, doc="a scan's parameters (the fields of reflearn.scans' RasterSpec, LissajousSpec, "
                     "SpiralSpec, Nurbs2DSpec; sample_time is the plant's step), e.g. {line_rate = 10, lines = 20}; "
                     "limits = {stroke_x, stroke_y [um], max_speed [um/s], max_accel [um/s2]}: the stage's, which "
                     "the scan is checked against (default: the plant profile's); rest_position = [x, y] [um]: "
                     "where the stage rests before a run, where the scan starts (default: the profile's, or [0, 0])")
    wave: dict = key({}, doc="a periodic task's parameters (reflearn.waves: the fields of SineSpec, TriangleSpec, "
                     "SawtoothSpec, MultisineSpec, ChirpSpec), e.g. {frequency = 100, amplitude = 10, periods = 20}: "
                     "amplitude [um] (half the peak-to-peak), offset [um] (default: its lowest point at "
                     "rest_position), periods or duration [s], ramp [s] (speed-up from and slow-down to rest, default one period); "
                     "rest_position [um] (default 0), rest [s], approach (default true: a minimum-jerk move from and "
                     "to the rest position at approach_speed [um/s]; false: refused where that is a step); sine: "
                     "frequency, phase [rad]; triangle: frequency, turnaround [s] or harmonics, window (the share of "
                     "each line the scan-window metrics count, default 0.8); sawtooth: frequency, retrace (share of "
                     "the period), window; multisine: frequencies, amplitudes, phases, or band = [low, high] and "
                     "count (Schroeder phases); chirp: frequency_start, frequency_end, duration, sweep (linear, log)")

    @property
    def axes(self) -> Axes:
        """x alone (nurbs, csv), or x and y (a scan)."""
        return axes_of(self.kind)

    def to_dict(self) -> dict:
        """The table; `scan` only for a scan, so that a single-axis scenario's table, and with it its
        digest (resume, sweeps), is what it was before scans existed."""
        out = super().to_dict()
        if self.kind not in SCAN_KINDS:
            del out["scan"]
        if self.kind not in wave_kinds():       # `wave` likewise only for a wave
            del out["wave"]
        return out


@section
class MethodSpec(_Spec):
    name: str = key(required=True, doc="label in tables and plots")
    generator: str = key("identity", choices=registry.GENERATOR_NAMES,
                         doc="offline generator: x_r = x_d, the DNN, the Forward-DNN feedforward, a generator FMU, "
                             "the identified linear model inverted with preview, a reference learnt on another "
                             "task carried to this one (generator_options.source), the DNN's reference plus "
                             "what was learnt beyond it on another task, carried (dnn_reference), or the one of "
                             "these the task's map onto a source predicts best (best_start)")
    model: str = key("", doc="DNN model folder (generator = 'dnn'; default models/dnn-HASH; trained first if absent), "
                     "or the x_r model of `reflearn identify` (generator = 'linear_inverse'; default or 'auto': the "
                     "plant identified once into models/ident-HASH)")
    generator_options: dict = key({}, doc="generator = 'linear_inverse': weight (regularisation, default 0.01); "
                                  "generator = 'dnn': band [Hz] (keep only the DNN's departure from x_d below it; "
                                  "0, the default: all of it), family, from_runs and seed (its training runs and "
                                  "seed, in place of [dnn]'s); generator = 'reference': source (a run folder, a "
                                  "CSV of time, x_d, x_r or a reference-player FMU, relative to the scenario), method and iteration (of a run folder), "
                                  "weight (of the linear inverse it adds); generator = 'dnn_reference': source, "
                                  "method and iteration as 'reference', and the DNN's (band, family, from_runs, seed); "
                                  "generator = 'best_start': as 'dnn_reference', source optional (without one: "
                                  "the DNN)")
    reuse_model: bool = key(False, doc="use `model` even if it was trained on another plant or data set "
                            "(robustness studies); the mismatch is written to metrics.json")
    generator_fmu: str = key("", doc="generator FMU path (generator = 'fmu')")
    learner: str = key("none", choices=registry.LEARNER_NAMES,
                       doc="online learner between iterations; fmu: the C learner FMU (learner_fmu); ilc_filtered, "
                           "ilc_norm_optimal and ilc_constrained (low, high [um], max_rate [um/s]) read an identified "
                           "model (learner_options.model, from `reflearn identify`); a scan takes each of them per axis "
                           "(the model-based ones read the diagonal channels of an identified coupled model, "
                           "learner_options.model its folder), or ilc_cross across the axes (the same model; "
                           "identified first when missing)")
    learner_fmu: str = key("bundled:ReferenceLearner", doc="learner = fmu: the learner FMU (path or "
                           "bundled:NAME); learner_options are its parameters, method = rbfnn, ilc_reference or ilc_uff")
    learner_options: dict = key({}, doc="keyword arguments of RbfnnLearner / IlcLearner; for learner = fmu "
                                "the FMU's parameters (fmus/ReferenceLearner/README.md); a model-based ILC's model "
                                "defaults to 'auto' (the plant identified once into models/ident-HASH) and its "
                                "q_cutoff to 'auto' (from that model and the first trial's error)")
    parameters: dict = key({}, doc="plant parameters for this method only")
    iterations: int = key(0, doc="iterations for this method (0: run.iterations)", min=0, max=MAX_ITERATIONS)


@section
class DnnSpec(_Spec):
    train_seeds: tuple[int, ...] = key([1, 2, 3, 4, 5, 6, 7, 8], doc="NURBS seeds of the training runs")
    train_duration: float = key(4.0, doc="duration of each training run [s]", min=0.3, max=1000)
    hidden: tuple[int, ...] = key([64, 64, 64], doc="hidden layer sizes")
    schedule: str = key("one_cycle", choices=("one_cycle", "constant"),
                        doc="learning-rate schedule: one cycle (warm-up, then annealing over `epochs`) or constant")
    epochs: int = key(12, doc="epochs (one_cycle: the schedule's length; constant: the most)", min=1, max=100_000)
    batch_size: int = key(512, doc="batch size", min=1, max=2 ** 24)
    learning_rate: float = key(2e-3, doc="Adam learning rate (one_cycle: its peak)", min=0, max=10)
    patience: int = key(30, doc="early-stopping patience [epochs without a better validation loss]",
                        min=1, max=100_000)
    seed: int = key(0, doc="training seed", **SEED)
    open_loop_parameters: dict = key({}, doc="plant parameters that switch the servo off, for the Forward-DNN's "
                                     "data (empty: the plant profile's)")
    family: str = key("nurbs", choices=("nurbs", "tasks"),
                      doc="training runs: the paper's random NURBS (20 Hz band), or the tasks stage users run "
                      "(sines, rounded triangles, multisines, chirps over the stroke up to `band`; dnn.family), "
                      "with the loop's linear part fitted first")
    band: float = key(0.0, doc="tasks family: its highest frequency [Hz]; 0: 3x the loop's identified bandwidth",
                      min=0, max=BIG)
    stroke: tuple[float, ...] = key([], doc="tasks family: [low, high] [um]; empty: the plant profile's stroke "
                        "(limits.stroke_x), else [0, 100]")
    speed: float = key(0.0, doc="tasks family: peak speed [um/s]; 0: a sine over an eighth of the stroke at `band`",
                       min=0, max=BIG)
    from_runs: tuple[str, ...] = key([], doc="run folders (relative to the scenario) whose methods' kept iterations, each "
                                     "a pair of measured x and played x_r on the same plant, are added to the "
                                     "inverse DNN's training runs (reflearn.experience; `reflearn train "
                                     "--from-runs`)")

    @classmethod
    def from_dict(cls, table: dict, file="<scenario>", prefix: str = ""):
        """A resolved [dnn] read back; one written before `schedule` existed trained at a constant rate."""
        return super().from_dict({"schedule": "constant", **table}, file, prefix)


DNN_OPTIONS = ("family", "from_runs", "seed")    # a DNN method's generator_options that set its own [dnn] keys


@section
class IdentifySpec(_Spec):
    """Optional: the identification run of `reflearn identify` (tools/identify.py)."""
    seed: int = key(7, doc="NURBS seed of the excitation's slow part (the stage's working range)", **SEED)
    duration: float = key(2.0, doc="length of the identification run [s]", min=0.3, max=1000.0)
    noise_rms: float = key(1.0, doc="RMS of the broadband noise added to x_r [um]", min=0, max=BIG)
    noise_cutoff: float = key(2000.0, doc="band edge of that noise [Hz]", min=0, max=BIG)
    uff_noise_rms: float = key(1.0, doc="RMS of the broadband noise on u_ff in its run [V] (where u_ff is mapped)",
                               min=0, max=BIG)
    uff_low_rms: float = key(10.0, doc="RMS of the added low-frequency noise on u_ff [V]: the integrating servo "
                             "passes little of u_ff below its bandwidth, so that band needs more excitation",
                             min=0, max=BIG)
    uff_low_cutoff: float = key(30.0, doc="band edge of that low-frequency noise [Hz]", min=0, max=BIG)
    n_taps: int = key(400, doc="length of the FIR model [samples]", min=2, max=100_000)
    gamma: float = key(1e-6, doc="weight of the decaying ridge prior of the least-squares fit", min=0, max=BIG)


@section
class TrialSpec(_Spec):
    """Optional: a real stage driven through its wave generator and data recorder (`reflearn trial`);
    with it, [plant] may be left out."""
    sample_time: float = key(required=True, doc="sample time of the reference table (the wave generator) [s]",
                             min=1e-9, max=1.0)
    table_unit: str = key("um", choices=("m", "mm", "um", "nm", "V"), doc="unit of the wave-generator table")
    table_resolution: float = key(1e-4, doc="the table's values are rounded to this, in table_unit (0: not rounded)",
                                  min=0, max=BIG)
    table_um_per_volt: float = key(0.0, doc="um per V of a table in V (table_unit = 'V')", min=0, max=BIG)
    trigger_window: float = key(0.005, doc="largest trigger offset between table and recording accepted [s]",
                                min=0, max=10)
    lead_in: float = key(-1.0, doc="rest at the first value before the reference, in the table [s] "
                         "(negative: trigger_window)", min=-1, max=100)
    lead_out: float = key(-1.0, doc="rest at the last value after the reference, in the table [s] "
                          "(negative: trigger_window)", min=-1, max=100)
    cycles: int = key(1, doc="a cyclic trial: the wave generator plays the table this many times back to back after "
                      "the settling cycles, the recorder captures them all, and the learner learns from their mean "
                      "(its sensor noise falls as 1 / sqrt(cycles)); the trajectory must end where it starts "
                      "(a periodic task: trajectory.wave.steady = true)", min=1, max=1000)
    settle_cycles: int = key(0, doc="a cyclic trial: cycles played first, while the stage settles into the changed "
                             "table, recorded but not averaged", min=0, max=1000)
    max_growth: float = key(2.0, doc="a trial whose e_rms exceeds this times the best so far stops the method "
                            "and hands back the best reference", min=1, max=BIG)
    saturation_time: float = key(0.001, doc="a recorded signal flat at its extreme this long while the reference "
                                 "moves counts as saturated [s]", min=0, max=100)
    recording: RecordingSpec = key(required=True, toml=(dict,), doc="the recording's columns (or .mat variables): "
                                   "x (required), x_r, u, time, each a name or {name, unit, scale}; for a scan also y "
                                   "(required), y_r, u_y; sample_time [s] "
                                   "when there is no time column; offset [s]: a known trigger offset, where no set "
                                   "point is recorded")
    limits: Limits = key(required=True, toml=(dict,), doc="stroke = [low, high] [um], max_rate [um/s]: a reference "
                         "never leaves them")

    @classmethod
    def _value(cls, name: str, value):
        if name == "recording":
            return RecordingSpec.from_dict(value)
        if name == "limits":
            return Limits(tuple(value["stroke"]), value["max_rate"])
        return super()._value(name, value)


# the file's sections: [section] -> (the Scenario's attribute, its dataclass); [[method]] is a list
SECTIONS = {"run": ("run", RunSpec), "plant": ("plant", PlantSpec), "trajectory": ("trajectory", TrajectorySpec),
            "method": ("methods", MethodSpec), "dnn": ("dnn", DnnSpec), "identify": ("identify", IdentifySpec),
            "trial": ("trial", TrialSpec)}
SCHEMA = {name: [cls.KEYS] if name == "method" else cls.KEYS for name, (_, cls) in SECTIONS.items()}


@dataclass(frozen=True)
class Scenario:
    """A resolved scenario (scenario.parse / load): every key checked and every default filled in.
    plant is None for a real stage ([trial] without [plant]); trial is None without [trial].
    to_dict() is the table scenario.json holds, from_dict reads it back; digest() hashes identity_dict()."""
    run: RunSpec
    plant: PlantSpec | None
    trajectory: TrajectorySpec
    methods: tuple[MethodSpec, ...]
    dnn: DnnSpec
    identify: IdentifySpec
    trial: TrialSpec | None = None

    def to_dict(self) -> dict:
        out = {}
        for name, (attr, _) in SECTIONS.items():
            value = getattr(self, attr)
            if name == "trial" and value is None:
                continue
            out[name] = [m.to_dict() for m in value] if name == "method" else None if value is None else value.to_dict()
        return out

    @classmethod
    def from_dict(cls, data: dict, file="<scenario>") -> Scenario:
        """A scenario from its resolved table (parse's, or a run folder's scenario.json / trial.json),
        without checking it again: a key it lacks gets its default (older run folders)."""
        values = {}
        for name, (attr, spec) in SECTIONS.items():
            table = data.get(name, [] if name == "method" else None if name in ("plant", "trial") else {})
            if name == "method":
                values[attr] = tuple(spec.from_dict(m, file, f"method[{i}].") for i, m in enumerate(table))
            else:
                values[attr] = None if table is None else spec.from_dict(table, file, f"{name}.")
        return cls(**values)

    @property
    def axes(self) -> Axes:
        return self.trajectory.axes

    def method(self, name: str) -> MethodSpec:
        return next(m for m in self.methods if m.name == name)

    def identity_dict(self) -> dict:
        """What makes this scenario what it is: each section's keys that differ from their defaults
        (_Spec.changed_dict) and the digest scheme's version. A run folder, a model or a sweep case made
        before a key was added with a default keeps its identity after it."""
        out = {"schema": DIGEST_SCHEME}
        for name, (attr, _) in SECTIONS.items():
            value = getattr(self, attr)
            if name == "trial" and value is None:
                continue
            out[name] = [m.changed_dict() for m in value] if name == "method" else \
                None if value is None else value.changed_dict()
        return out

    def digest(self) -> str:
        """sha256 of identity_dict() with its keys sorted: what run folders, checkpoints and sweeps compare."""
        return hashlib.sha256(json.dumps(self.identity_dict(), sort_keys=True).encode()).hexdigest()


# units a recording or a table may use, as factors to ours (um for positions, s for time, V for voltages)
LENGTH_UNITS = {"m": 1e6, "mm": 1e3, "um": 1.0, "nm": 1e-3}
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
RECORDED_SIGNALS = {"x": "measured position", "x_r": "the set point as the controller saw it (exact trigger "
                    "alignment)", "u": "amplifier voltage (checked for saturation)", "time": "time",
                    "y": "measured position of axis y (a scan)", "y_r": "the set point of axis y as the controller "
                    "saw it", "u_y": "amplifier voltage of axis y"}


@dataclass(frozen=True)
class RecordedAxis:
    """[trial.recording]'s signals of one axis: measured position, set point, amplifier voltage."""
    axis: str
    measured: str
    reference: str
    voltage: str


def recorded_axes(axes: Axes) -> tuple[RecordedAxis, ...]:
    """The recording's signals per axis: x, x_r, u for axis x (as for one axis), and axis_signals' names
    for the others (y, y_r, u_y)."""
    out = []
    for i, a in enumerate(axes.names):
        s = axis_signals(a, True)
        out.append(RecordedAxis(a, s.measured, s.reference, "u" if i == 0 else s.voltage))
    return tuple(out)


VOLTAGE_SIGNALS = tuple(r.voltage for r in recorded_axes(XY))


def _check_table(file, prefix: str, table: dict, schema: dict) -> dict:
    out = {}
    for key in table:
        if key not in schema:
            raise ScenarioError(file, f"{prefix}{key}",
                                f"unknown key (expected one of: {', '.join(schema)})")
    for key, f in schema.items():
        name = f"{prefix}{key}"
        if key not in table:
            if f.required:
                raise ScenarioError(file, name, f"missing (required: {f.doc})")
            out[key] = copy.deepcopy(f.default)
            continue
        value = table[key]
        if (isinstance(value, bool) and bool not in f.types) or not isinstance(value, f.types):
            want = " or ".join({int: "an integer", float: "a number", str: "a string", dict: "a table",
                                list: "a list", bool: "true or false"}[t] for t in f.types)
            raise ScenarioError(file, name, f"expected {want}, got {value!r}")
        if f.choices is not None and value not in f.choices:
            raise ScenarioError(file, name, f"expected one of {', '.join(map(repr, f.choices))}, got {value!r}")
        if set(f.types) & {int, float} and f.choices is None:
            _check_range(file, name, value, f.min, f.max)
        out[key] = float(value) if f.types == NUM else value
    return out


def _check_range(file, key: str, value, low, high) -> None:
    """The one rule for every number of a scenario: finite and within [low, high]."""
    if isinstance(value, float) and not math.isfinite(value) or not low <= value <= high:
        raise ScenarioError(file, key, f"must be a finite number in [{low:.12g}, {high:.12g}], got {value!r}")


def _check_map(file, table: dict, axes: Axes) -> dict:
    out = {}
    known = axes.inputs() + axes.outputs()
    for sig, entry in table.items():
        key = f"plant.map.{sig}"
        if sig not in known:
            listed = "x_r, x, u_ff, d, x_true or u" if not axes.multi else \
                f"one of: {', '.join(known)}, the signals of a scan's axes {' and '.join(axes.names)}"
            raise ScenarioError(file, key, f"unknown signal (expected {listed})")
        if isinstance(entry, str):
            out[sig] = {"name": entry}
        elif isinstance(entry, dict):
            extra = set(entry) - {"name", "scale"}
            if extra or "name" not in entry:
                raise ScenarioError(file, key, "expected a variable name or a table {name = \"...\", scale = number}")
            if not isinstance(entry["name"], str):
                raise ScenarioError(file, key + ".name", f"expected a string, got {entry['name']!r}")
            if "scale" in entry:
                scale = entry["scale"]
                if isinstance(scale, bool) or not isinstance(scale, NUM) or scale == 0:
                    raise ScenarioError(file, key + ".scale", f"expected a non-zero number, got {scale!r}")
                _check_range(file, key + ".scale", scale, -1e12, 1e12)
            out[sig] = dict(entry)
        else:
            raise ScenarioError(file, key, f"expected a variable name or a table, got {entry!r}")
    return out


def _check_recorded_signal(file, sig: str, entry) -> dict:
    """One [trial.recording] column: {name, unit, scale} (scale: to our unit)."""
    key = f"trial.recording.{sig}"
    if sig not in RECORDED_SIGNALS:
        raise ScenarioError(file, key, f"unknown signal (expected one of: {', '.join(RECORDED_SIGNALS)}, "
                            "sample_time, offset)")
    entry = {"name": entry} if isinstance(entry, str) else entry
    if not isinstance(entry, dict) or set(entry) - {"name", "unit", "scale"} or not isinstance(
            entry.get("name"), str) or not entry["name"]:
        raise ScenarioError(file, key, "expected a column name or a table {name = \"...\", unit = \"...\"}")
    voltage = sig in VOLTAGE_SIGNALS
    units = TIME_UNITS if sig == "time" else {"V": 1.0} if voltage else {**LENGTH_UNITS, "V": None}
    unit = entry.get("unit", "s" if sig == "time" else "V" if voltage else "um")
    if not isinstance(unit, str) or unit not in units:
        raise ScenarioError(file, key + ".unit", f"expected one of {', '.join(units)}, got {unit!r}")
    scale = entry.get("scale", units[unit])
    if scale is None or isinstance(scale, bool) or not isinstance(scale, NUM) or not 0 < abs(scale) < float("inf"):
        raise ScenarioError(file, key + ".scale", "a position in V needs scale = um per V (a non-zero number)"
                            if unit == "V" else f"expected a non-zero number, got {scale!r}")
    return {"name": entry["name"], "unit": unit, "scale": float(scale)}


def _check_limits(file, limits: dict) -> dict:
    """[trial.limits]: stroke = [low, high] [um] and max_rate [um/s]."""
    for key in limits:
        if key not in ("stroke", "max_rate"):
            raise ScenarioError(file, f"trial.limits.{key}", "unknown key (expected stroke, max_rate)")
    v = limits.get("stroke")
    if not (isinstance(v, list) and len(v) == 2 and all(isinstance(a, NUM) and not isinstance(a, bool) for a in v)
            and -float("inf") < v[0] < v[1] < float("inf")):
        raise ScenarioError(file, "trial.limits.stroke", f"expected [low, high] with low < high, got {v!r}")
    limits["stroke"] = [float(v[0]), float(v[1])]
    rate = limits.get("max_rate")
    if isinstance(rate, bool) or not isinstance(rate, NUM) or not 0 < rate < float("inf"):
        raise ScenarioError(file, "trial.limits.max_rate", f"expected a positive number [um/s], got {rate!r}")
    limits["max_rate"] = float(rate)
    return limits


def _check_trial(file, trial: dict) -> dict:
    """[trial]'s nested tables: the recording's columns with their units, and the stage's limits."""
    rec, out = dict(trial["recording"]), {}
    sample_time = rec.pop("sample_time", 0.0)
    offset = rec.pop("offset", None)
    if offset is not None and (isinstance(offset, bool) or not isinstance(offset, NUM) or not abs(offset) < float("inf")):
        raise ScenarioError(file, "trial.recording.offset", f"expected a number [s], got {offset!r}")
    if isinstance(sample_time, bool) or not isinstance(sample_time, NUM) or not 0 <= sample_time < float("inf"):
        raise ScenarioError(file, "trial.recording.sample_time", f"expected a number >= 0 [s], got {sample_time!r}")
    for sig, entry in rec.items():
        out[sig] = _check_recorded_signal(file, sig, entry)
    if "x" not in out:
        raise ScenarioError(file, "trial.recording.x", "missing: the column of the measured position")
    if "time" not in out and not sample_time:
        raise ScenarioError(file, "trial.recording.sample_time", "required when the recording has no time column")
    if "x_r" not in out and offset is None:
        raise ScenarioError(file, "trial.recording.x_r", "missing: the recorded set point is needed to estimate the "
                            "trigger offset (the position alone cannot tell the offset from the closed loop's lag, and "
                            "the learner would learn the difference); map it, or give trial.recording.offset, the "
                            "known offset [s] of the recorder's start after the wave generator's")
    if "x_r" in out and offset is not None:
        raise ScenarioError(file, "trial.recording.offset", "give either a recorded set point x_r (the offset is "
                            "estimated) or a fixed offset, not both")
    out["sample_time"] = float(sample_time)
    out["offset"] = None if offset is None else float(offset)
    trial["recording"] = out
    trial["limits"] = _check_limits(file, dict(trial["limits"]))
    if trial["table_unit"] == "V" and not trial["table_um_per_volt"]:
        raise ScenarioError(file, "trial.table_um_per_volt", "required when table_unit = 'V'")
    cyclic = trial["cycles"] + trial["settle_cycles"] > 1
    for key in ("lead_in", "lead_out"):
        if cyclic and trial[key] > 0:
            raise ScenarioError(file, f"trial.{key}", "a cyclic trial's table is played back to back (trial.cycles, "
                                "trial.settle_cycles): a rest in it would be in every cycle; leave it out (the "
                                "settling cycles take its place)")
        if trial[key] < 0:
            trial[key] = 0.0 if cyclic else trial["trigger_window"]
    return trial


def _check_recorded_axes(file, rec: dict, axes: Axes, kind: str) -> None:
    """[trial.recording]'s columns of the trajectory's axes: each axis's measured position, and a set point
    for every axis or none (one trigger offset for all: the recorder's channels share its trigger); no column
    of an axis the trajectory does not have."""
    mine = recorded_axes(axes)
    theirs = [r for r in recorded_axes(XY) if r.axis not in axes.names]
    for r in theirs:
        for sig in (r.measured, r.reference, r.voltage):
            if sig in rec:
                raise ScenarioError(file, f"trial.recording.{sig}", f"a column of axis {r.axis}, but the trajectory "
                                    f"({kind}) has axis {', '.join(axes.names)} only (a scan of two axes: "
                                    f"trajectory.kind = {' or '.join(map(repr, SCAN_KINDS))})")
    for r in mine[1:]:
        if r.measured not in rec:
            raise ScenarioError(file, f"trial.recording.{r.measured}", f"missing: the column of the measured position "
                                f"of axis {r.axis} (the trajectory, {kind}, is a scan of axes {', '.join(axes.names)})")
        if r.reference in rec and mine[0].reference not in rec:
            raise ScenarioError(file, f"trial.recording.{mine[0].reference}", f"missing: {r.reference} is recorded, "
                                f"and the trigger offset is estimated from the set points of all axes that have one")


def _check_parameters(file, prefix: str, table: dict) -> dict:
    for k, v in table.items():
        if isinstance(v, bool) or not isinstance(v, NUM):
            raise ScenarioError(file, f"{prefix}{k}", f"expected a number, got {v!r}")
        _check_range(file, f"{prefix}{k}", v, -1e15, 1e15)
    return dict(table)


def parse(data: dict, file="<scenario>", base_dir: Path | None = None) -> Scenario:
    """Check a scenario table and fill in every default; returns the resolved scenario."""
    return Scenario.from_dict(_resolve(data, file, base_dir), file)


def _resolve(data: dict, file, base_dir: Path | None) -> dict:
    """The checks of parse on the raw table; returns the resolved table (Scenario.to_dict's form)."""
    for key in data:
        if key not in SCHEMA:
            raise ScenarioError(file, key, f"unknown section (expected one of: {', '.join(SCHEMA)})")
    if "run" not in data:
        raise ScenarioError(file, "run", "missing section [run]")
    out = {}
    for section, schema in SCHEMA.items():
        if isinstance(schema, list):
            items = data.get(section, [{"name": "PID"}])
            if not isinstance(items, list) or not items:
                raise ScenarioError(file, section, "expected one or more [[method]] tables")
            if len(items) > MAX_METHODS:
                raise ScenarioError(file, section, f"{len(items)} [[method]] tables, more than the {MAX_METHODS} a "
                                    "scenario may have (a sweep varies one method's keys: reflearn sweep)")
            out[section] = [_check_table(file, f"{section}[{i}].", item, schema[0]) if isinstance(item, dict)
                            else _raise(file, f"{section}[{i}]", "expected a table") for i, item in enumerate(items)]
            _check_folder_names(file, [m["name"] for m in out[section]])
        else:
            if section == "trial" and section not in data:     # optional: a real stage instead of [plant]
                continue
            table = data.get(section, {})
            if not isinstance(table, dict):
                raise ScenarioError(file, section, "expected a table")
            out[section] = _check_table(file, f"{section}.", table, schema)
    if "trial" in out:
        out["trial"] = _check_trial(file, out["trial"])
        if "plant" not in data:          # a real stage: no plant FMU
            out["plant"] = None
    if out["plant"] is not None:
        out["plant"]["map"] = _check_map(file, out["plant"]["map"], axes_of(out["trajectory"]["kind"]))
        out["plant"]["parameters"] = _check_parameters(file, "plant.parameters.", out["plant"]["parameters"])
        unknown = sorted(set(out["plant"]["profile"]) - set(profile.KEYS))
        if unknown:       # the values are checked with the FMU's own profile they change (wiring.plant_profile)
            raise ScenarioError(file, f"plant.profile.{unknown[0]}", f"unknown key (expected one of: "
                                f"{', '.join(profile.KEYS)})")
    out["dnn"]["open_loop_parameters"] = _check_parameters(file, "dnn.open_loop_parameters.",
                                                           out["dnn"]["open_loop_parameters"])
    _check_run_list(file, "dnn.from_runs", out["dnn"]["from_runs"])
    for i, m in enumerate(out["method"]):
        m["parameters"] = _check_parameters(file, f"method[{i}].parameters.", m["parameters"])
        _check_dnn_options(file, f"method[{i}].generator_options.", m["generator_options"])
        if m["generator"] == registry.FMU_GENERATOR and not m["generator_fmu"]:
            raise ScenarioError(file, f"method[{i}].generator_fmu", "required when generator = 'fmu'")
    traj = out["trajectory"]
    _check_trajectory(file, traj)
    _check_axes(file, traj, out["method"])
    if "trial" in out:
        _check_recorded_axes(file, out["trial"]["recording"], axes_of(traj["kind"]),
                             traj["kind"])
    _check_folder_names(file, [out["run"]["name"]], "run.name")
    _check_continuous(file, out)
    _check_bundled(file, out)
    _resolve_paths(out, Path(base_dir) if base_dir else Path.cwd())
    if not out["run"]["out"]:
        out["run"]["out"] = str(Path("results") / out["run"]["name"])
    return out


def _resolve_paths(out: dict, base: Path) -> None:
    """Every file path the scenario names, made absolute relative to the scenario's folder `base`."""
    traj = out["trajectory"]
    for m in out["method"]:          # a learner's identified model, relative to the scenario like other paths
        if isinstance(m["learner_options"].get("model"), str) and m["learner"] != registry.FMU_LEARNER and \
                m["learner_options"]["model"] != registry.AUTO_MODEL:
            m["learner_options"]["model"] = str((base / m["learner_options"]["model"]).resolve())
    sources = [(m["generator_options"], "source") for m in out["method"]
               if isinstance(m["generator_options"].get("source"), str)]       # generator = "reference"'s
    out["dnn"]["from_runs"] = _resolved_list(out["dnn"]["from_runs"], base)
    for m in out["method"]:          # a DNN method's own runs (wiring.with_method_dnn)
        if isinstance(m["generator_options"].get("from_runs"), list):
            m["generator_options"]["from_runs"] = _resolved_list(m["generator_options"]["from_runs"], base)
    for holder, key in [(out["plant"] or {"fmu": ""}, "fmu"), (traj, "file")] + [(m, "model") for m in out["method"]] \
            + [(m, "generator_fmu") for m in out["method"]] + sources:
        v = holder[key]
        if v and not (key == "model" and v == registry.AUTO_MODEL) and not v.startswith("bundled:") and \
                not Path(v).is_absolute():
            holder[key] = str((base / v).resolve())


def _check_dnn_options(file, prefix: str, opts: dict) -> None:
    """A method's own [dnn] keys among its generator_options (DNN_OPTIONS) checked as [dnn]'s are."""
    if "from_runs" in opts:
        _check_run_list(file, f"{prefix}from_runs", opts["from_runs"])
    own = {k: DnnSpec.KEYS[k] for k in DNN_OPTIONS if k in opts and k != "from_runs"}
    _check_table(file, prefix, {k: opts[k] for k in own}, own)


def _check_run_list(file, where: str, value) -> None:
    if not isinstance(value, list) or not all(isinstance(p, str) and p for p in value):
        raise ScenarioError(file, where, f"expected a list of run folders (paths), got {value!r}")


def _resolved_list(paths: list, base: Path) -> list:
    """Each path of a list (a string; anything else is left for its check) absolute relative to `base`."""
    return [str((base / p).resolve()) if isinstance(p, str) and not Path(p).is_absolute() else p for p in paths]


def _check_continuous(file, out: dict) -> None:
    """The keys of a continuous run (run.reset = false) only there, and not in a trial."""
    for name, default in (("return_time", 0), ("cycles", 1), ("settle_cycles", 0)):
        if out["run"]["reset"] and out["run"][name] != default:
            raise ScenarioError(file, f"run.{name}", "only for a continuous run (run.reset = false)")
    if "trial" in out and not out["run"]["reset"]:
        raise ScenarioError(file, "run.reset", "a trial's stage runs as it runs: reset = false is for the master's "
                            "plant FMU")


def _check_trajectory(file, traj: dict) -> None:
    if traj["kind"] == "csv" and not traj["file"]:
        raise ScenarioError(file, "trajectory.file", "required when kind = 'csv'")
    if traj["dt_min"] > traj["dt_max"]:
        raise ScenarioError(file, "trajectory.dt_min", "must not exceed trajectory.dt_max")
    if traj["low"] >= traj["high"]:
        raise ScenarioError(file, "trajectory.low", f"must be below trajectory.high ({traj['high']:g})")
    _check_scan(file, traj)
    if traj["kind"] in wave_kinds():          # the values too (reflearn.waves), each named by its key
        from .waves import WaveError, check as check_wave
        try:
            check_wave(traj["kind"], traj["wave"])
        except WaveError as e:
            raise ScenarioError(file, f"trajectory.wave.{e.param}", e.message) from None
    elif traj["wave"]:
        raise ScenarioError(file, "trajectory.wave", "only for a periodic task "
                            f"(kind = {' or '.join(map(repr, wave_kinds()))})")
    if traj["kind"] == "nurbs" and traj["duration"] < 0.3:
        raise ScenarioError(file, "trajectory.duration", "a NURBS trajectory needs at least 0.3 s "
                            "(0.1 s at rest at each end, and room to move)")


def _check_scan(file, traj: dict) -> None:
    """trajectory.scan: the parameters of the scan kind (their values are checked when the scan is made)."""
    from .scans import SCANS, ScanLimits
    if traj["kind"] not in SCAN_KINDS:
        if traj["scan"]:
            raise ScenarioError(file, "trajectory.scan", f"only for a scan (kind = {' or '.join(map(repr, SCAN_KINDS))})")
        return
    spec = SCANS[scan_name(traj["kind"])][0]
    known = [f.name for f in fields(spec) if f.name != "sample_time"] + ["limits", "rest_position"]
    for name in traj["scan"]:
        if name not in known:
            raise ScenarioError(file, f"trajectory.scan.{name}", f"unknown parameter of a {traj['kind']} scan "
                                f"(expected one of: {', '.join(known)})")
    if "rest_position" in traj["scan"]:
        _check_pair(file, "trajectory.scan.rest_position", traj["scan"]["rest_position"], ordered=False)
    limits = traj["scan"].get("limits", {})
    allowed = [f.name for f in fields(ScanLimits)]
    if not isinstance(limits, dict) or set(limits) - set(allowed):
        raise ScenarioError(file, "trajectory.scan.limits", f"expected a table of the stage's limits with keys "
                            f"among {', '.join(allowed)} (defaults: the plant profile's)")
    for name, value in limits.items():
        key = f"trajectory.scan.limits.{name}"
        if name.startswith("stroke_"):
            _check_pair(file, key, value, ordered=True)
        elif isinstance(value, bool) or not isinstance(value, NUM) or not 0 < value < float("inf"):
            raise ScenarioError(file, key, f"expected a finite number > 0, got {value!r}")


def _check_pair(file, key: str, value, ordered: bool) -> None:
    """[a, b] of two finite numbers [um] (ordered: a < b, a stroke)."""
    if not isinstance(value, list) or len(value) != 2 or any(
            isinstance(v, bool) or not isinstance(v, NUM) or not math.isfinite(v) for v in value):
        raise ScenarioError(file, key, f"expected [a, b], two finite numbers [um], got {value!r}")
    if ordered and not value[0] < value[1]:
        raise ScenarioError(file, key, f"expected [low, high] with low < high, got {value!r}")


def _check_axes(file, traj: dict, methods: list[dict]) -> None:
    """A scan's methods: a generator per axis (every learner works per axis: per_axis.PerAxisLearner);
    ilc_cross only for a scan."""
    scan = traj["kind"] in SCAN_KINDS
    per_axis = registry.per_axis_generators()
    for i, m in enumerate(methods):
        if scan and m["generator"] not in per_axis:
            raise ScenarioError(file, f"method[{i}].generator", f"{m['generator']!r} is single-axis; a scan "
                                f"({traj['kind']}) takes {' or '.join(map(repr, per_axis))}, one per axis")
        if not scan and m["learner"] in registry.cross_learners():
            raise ScenarioError(file, f"method[{i}].learner", f"{m['learner']!r} learns across the axes of a scan "
                                f"(trajectory.kind = {' or '.join(map(repr, SCAN_KINDS))})")


def wave_kinds() -> tuple[str, ...]:
    """The periodic tasks of one axis (reflearn.waves, imported when a scenario is read: it needs numpy,
    which `reflearn --help` does not)."""
    from .waves import KINDS
    return KINDS


def axes_of(kind: str) -> Axes:
    """The axes of a trajectory kind: x and y for a scan, x alone otherwise."""
    return XY if kind in SCAN_KINDS else SINGLE


def scan_name(kind: str) -> str:
    """reflearn.scans' name of a trajectory kind (nurbs_xy: its 2-D NURBS)."""
    return "nurbs" if kind == "nurbs_xy" else kind


def _check_folder_names(file, names: list[str], key: str = "method.name") -> None:
    """Each name becomes a folder (results.safe_name): it must be one, safe, and distinct from the others."""
    from .results import safe_name
    seen = {}
    for name in names:
        if not FOLDER_NAME.fullmatch(name) or ".." in name or len(name) > 100:
            raise ScenarioError(file, key, f"{name!r} is not a safe folder name (letters, digits, space and "
                                "_ . , + ( ) -, starting with a letter or digit, no '..', at most 100 characters)")
        folder = safe_name(name).lower()
        if folder in RESERVED and key != "run.name":
            raise ScenarioError(file, key, f"{name!r} is the name of a folder the run itself writes")
        if folder in seen:
            raise ScenarioError(file, key, f"{seen[folder]!r} and {name!r} would share the folder {folder!r}: "
                                "method names must differ as folder names")
        seen[folder] = name


def _check_bundled(file, out: dict) -> None:
    """bundled:NAME names one of our FMUs, never a path (which would escape isolation as if it were ours)."""
    for key, v in [("plant.fmu", (out["plant"] or {}).get("fmu", ""))] + [
            (f"method[{i}].learner_fmu", m["learner_fmu"]) for i, m in enumerate(out["method"])]:
        if v.startswith("bundled:") and not BUNDLED.fullmatch(v):
            raise ScenarioError(file, key, f"{v!r}: a bundled FMU is named by a bare name (bundled:NAME, letters, "
                                "digits and _); give a vendor FMU as a path")


def _raise(file, key, msg):
    raise ScenarioError(file, key, msg)


def set_override(data: dict, assignment: str, file="--set") -> None:
    """Apply `key.sub=value` (value parsed as a TOML value, else a string) to raw scenario data.

    `method.learner=rbfnn` sets the key in every method; `method[1].learner=...` in one."""
    if "=" not in assignment:
        raise ScenarioError(file, assignment, "expected KEY=VALUE")
    key, raw = assignment.split("=", 1)
    key = key.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    parts = key.split(".")
    if not key or any(not p for p in parts) or (parts[0].startswith("method") and len(parts) < 2):
        raise ScenarioError(file, key, "expected SECTION.KEY=VALUE (e.g. run.iterations=3, method.learner=rbfnn)")
    if parts[0].startswith("method"):
        methods = data.setdefault("method", [{"name": "PID"}])
        if parts[0] == "method":
            targets = methods
        else:
            try:
                targets = [methods[int(parts[0][len("method["):-1])]]
            except (ValueError, IndexError):
                raise ScenarioError(file, key, "no such method") from None
        for m in targets:
            _assign(m, parts[1:], value, file, key)
    else:
        _assign(data, parts, value, file, key)


def _assign(table: dict, parts: list[str], value, file, key) -> None:
    for p in parts[:-1]:
        table = table.setdefault(p, {})
        if not isinstance(table, dict):
            raise ScenarioError(file, key, f"{p} is a value, not a table")
    table[parts[-1]] = value


def load(path: str | Path, overrides: list[str] = ()) -> Scenario:
    path = Path(path)
    if not path.exists():
        raise ScenarioError(path, "(file)", "no such file")
    try:
        if not path.is_file() or path.stat().st_size > MAX_SCENARIO_BYTES:
            raise ScenarioError(path, "(file)", f"not a regular file of at most {MAX_SCENARIO_BYTES} bytes")
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as e:
        raise ScenarioError(path, "(file)", f"not UTF-8 text ({e.reason} at byte {e.start})") from None
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(path, "(syntax)", f"not valid TOML: {e}") from None
    except OSError as e:
        raise ScenarioError(path, "(file)", f"cannot read it ({e.strerror})") from None
    for o in overrides:
        set_override(data, o)
    return parse(data, file=path, base_dir=path.parent)


def _show(value) -> str:
    if isinstance(value, str):
        return f'`"{value}"`' if value else '`""`'
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    return f"`{json.dumps(value)}`".replace('{"', "{").replace('": ', " = ").replace(', "', ", ")


def _range(f: F) -> str:
    lo, hi = f.min, f.max
    if lo is not None and hi is not None:
        return f"{lo:g} .. {hi:g}"
    return f">= {lo:g}" if lo is not None else (f"<= {hi:g}" if hi is not None else "")


def key_table() -> str:
    """Every scenario key with its type, default, allowed values and description, as the
    markdown table scenarios/README.md shows (generated from SCHEMA; a test keeps them equal)."""
    rows = ["| key | type | default | allowed | what |", "|---|---|---|---|---|"]
    for section, keys in SCHEMA.items():
        many = isinstance(keys, list)
        for key, f in (keys[0] if many else keys).items():
            types = "number" if set(f.types) == {int, float} else " or ".join(
                {int: "integer", float: "number", str: "string", bool: "boolean", dict: "table", list: "array"}[t]
                for t in f.types)
            allowed = ", ".join(_show(c) for c in f.choices) if f.choices else _range(f)
            rows.append(f"| `{section}{'[]' if many else ''}.{key}` | {types} | "
                        f"{'required' if f.required else _show(f.default)} | {allowed} | {f.doc.replace('|', '/')} |")
    return "\n".join(rows)


if __name__ == "__main__":      # `python -m reflearn.scenario`: the key table of scenarios/README.md
    print(key_table())
