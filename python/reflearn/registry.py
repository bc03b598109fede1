"""Every learner and generator a scenario can name, declared once.

An entry says what the scenario key `method.learner` / `method.generator` accepts, how the part is made,
and what it needs and supports: an identified model, one per axis of a scan or one across its axes, a
learner-FMU form (`reflearn export --learner`), and whether `reflearn trial` can use it (a stage driven
through its wave generator takes x_r only). The scenario schema and key table, the wiring, the learner-FMU
export and the trials read these entries; nothing else names a learner or a generator.

A factory is named as "module:attribute" inside this package (ours: imported when first made, so that
reading a scenario imports no learner), or given as a callable (a learner registered from outside:
`register_learner`). Nothing a scenario says is ever imported: it can only pick a registered name.

Adding a learner: write its class (the roles.Learner protocol: start, update, state, set_state; its
keyword options checked in __init__, raising ValueError or TypeError with the option's name), then one
LearnerEntry below (or `register_learner(LearnerEntry(...))` from your own module).
"""
from __future__ import annotations

import importlib
import inspect
from dataclasses import dataclass, field
from typing import Callable


@dataclass(frozen=True)
class LearnerEntry:
    """One online learner.

    factory: the class or function, called as factory(sample_time=Ts, **fixed, **learner_options).
    needs_model: learner_options.model is an identified model (`reflearn identify`; on a scan the folder of
      a coupled model, whose diagonal channels the per-axis learners read); identified first when missing.
    axes: "per_axis" (a scan gets one per axis) or "across" (one learner over all axes of a scan; scans only).
    fmu_method: the learner FMU's `method` that runs the same law (fmus/ReferenceLearner), None if none.
    fmu_options: learner option -> learner-FMU parameter; None: the factory's own keyword names.
    trial: usable by `reflearn trial` (only x_r reaches the stage there).
    predict: the predicted convergence from identified models, called as predict(models, options) with
      models {channel: FirModel} (the channels identified: "x_r", and "u_ff" where the stage has that input)
      and the method's learner_options (the fixed ones included, `model` left out); returns
      learn.convergence.summary's dict (max_factor, at_hz, margin, predicted, and the curve), or raises
      ValueError (a channel it needs was not identified). None: the learner has no prediction.
      `reflearn validate --identify` predicts every learner that has one; a run records it in metrics.json
      (`convergence`) for a method whose learner has its identified model (learner_options.model: the
      model-based learners' own, for the others the prediction's only).
    """
    name: str
    factory: str | Callable
    doc: str
    fixed: dict = field(default_factory=dict)
    needs_model: bool = False
    axes: str = "per_axis"
    fmu_method: str | None = None
    fmu_options: dict | None = None
    trial: bool = True
    predict: str | Callable | None = None

    def prediction(self, models: dict, options: dict | None = None) -> dict:
        """predict(models, fixed + options without `model`); ValueError when there is no prediction."""
        if self.predict is None:
            raise ValueError(f"learner {self.name!r} has no convergence prediction")
        opts = {k: v for k, v in {**self.fixed, **(options or {})}.items() if k != "model"}
        return _resolve(self.predict)(models, opts)

    def make(self, sample_time: float, **options):
        return _resolve(self.factory)(sample_time=sample_time, **self.fixed, **options)

    def option_names(self) -> tuple[str, ...]:
        """The options the factory takes (beyond sample_time and the fixed ones)."""
        params = inspect.signature(_resolve(self.factory)).parameters
        return tuple(n for n, p in params.items() if n not in ("self", "sample_time", *self.fixed)
                     and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY))

    def fmu_parameters(self) -> dict:
        """learner option -> learner-FMU parameter (fmu_options, or the same names)."""
        if self.fmu_options is not None:
            return dict(self.fmu_options)
        return {n: n for n in self.option_names()}


@dataclass(frozen=True)
class GeneratorEntry:
    """One offline generator (the first command from x_d).

    make: called as make(prepared, resolved, plant, file) -> Generator by reflearn.wiring, where the
      generators' makers live; `prepared` (wiring.Prepared) holds the method and what `prepares` made.
    prepares: what making it may need first: "inverse" (a trained DNN of the closed loop's inverse),
      "forward" (a trained DNN of the open-loop stage's inverse), "identified" (an identified model), a tuple
      of those (made in its order), or None.
    per_axis: a scan takes it, one per axis. trial: usable by `reflearn trial`. carries: it starts from a
      reference learnt on another task (generator_options.source; a task table gives it the source row's run).
    learns_source: its DNN is trained with the pairs of that source's run added, where the source is a run folder
      (as [dnn] from_runs adds runs: reflearn.experience).
    """
    name: str
    make: str | Callable
    doc: str
    prepares: str | tuple | None = None
    per_axis: bool = False
    trial: bool = False
    carries: bool = False
    learns_source: bool = False

    def build(self, prepared, resolved, plant, file):
        return _resolve(self.make)(prepared, resolved, plant, file)

    def prepared_kinds(self) -> tuple:
        """What `prepares` names, as a tuple."""
        if self.prepares is None:
            return ()
        return self.prepares if isinstance(self.prepares, tuple) else (self.prepares,)


def _resolve(target: str | Callable) -> Callable:
    if callable(target):
        return target
    module, attr = target.split(":")
    found = importlib.import_module(f"reflearn.{module}")
    for part in attr.split("."):          # "module:Class.method" names a class's (class) method
        found = getattr(found, part)
    return found


NO_LEARNER = "none"         # keeps the generator's command (roles.NoLearner)
FMU_LEARNER = "fmu"         # the C learner FMU given by method.learner_fmu (learn.fmu_learner.FmuLearner)
AUTO_MODEL = "auto"         # learner_options.model / method.model: the plant's own identified model, made once
FMU_GENERATOR = "fmu"       # a generator FMU given by method.generator_fmu

LEARNERS: dict[str, LearnerEntry] = {}
GENERATORS: dict[str, GeneratorEntry] = {}


def register_learner(entry: LearnerEntry) -> LearnerEntry:
    """Add a learner under entry.name (refused if the name is taken); returns the entry."""
    if entry.name in LEARNERS or entry.name in (NO_LEARNER, FMU_LEARNER):
        raise ValueError(f"a learner named {entry.name!r} is registered already")
    if entry.axes not in ("per_axis", "across"):
        raise ValueError(f"learner {entry.name!r}: axes is 'per_axis' or 'across', not {entry.axes!r}")
    LEARNERS[entry.name] = entry
    return entry


def unregister_learner(name: str) -> None:
    LEARNERS.pop(name)


def register_generator(entry: GeneratorEntry) -> GeneratorEntry:
    if entry.name in GENERATORS:
        raise ValueError(f"a generator named {entry.name!r} is registered already")
    GENERATORS[entry.name] = entry
    return entry


def learner(name: str) -> LearnerEntry:
    return LEARNERS[name]


def generator(name: str) -> GeneratorEntry:
    return GENERATORS[name]


class Names:
    """The names a scenario key accepts, read from the registry when asked (a learner registered after
    the schema was built is accepted too): what scenario.F.choices iterates and tests membership of."""

    def __init__(self, names: Callable[[], list[str]]):
        self._names = names

    def __iter__(self):
        return iter(self._names())

    def __contains__(self, value) -> bool:
        return value in self._names()

    def __len__(self) -> int:
        return len(self._names())


LEARNER_NAMES = Names(lambda: [NO_LEARNER, *LEARNERS, FMU_LEARNER])
GENERATOR_NAMES = Names(lambda: list(GENERATORS))


def cross_learners() -> tuple[str, ...]:
    return tuple(n for n, e in LEARNERS.items() if e.axes == "across")


def per_axis_generators() -> tuple[str, ...]:
    return tuple(n for n, e in GENERATORS.items() if e.per_axis)


def trial_generators() -> tuple[str, ...]:
    return tuple(n for n, e in GENERATORS.items() if e.trial)


def fmu_learners() -> tuple[str, ...]:
    """Learners with a learner-FMU form (`reflearn export --learner`), the FMU itself included."""
    return tuple(n for n, e in LEARNERS.items() if e.fmu_method is not None) + (FMU_LEARNER,)


# ---------------- the bundled learners and generators ----------------

ILC_FMU_OPTIONS = {"gain": "ilc_gain", "lead": "ilc_lead", "q_cutoff": "ilc_q_cutoff",
                   "error_to_volts": "error_to_volts", "patience": "patience"}
# the RBFNN's options are the FMU's parameter names; `model` (the prediction's) has none
RBFNN_FMU_OPTIONS = {n: n for n in ("alpha", "K", "Q", "gain", "nodes", "spacing", "width", "cutoff", "q_cutoff",
                                    "init_rate", "init_tol", "init_max_epochs", "patience")}

for _entry in (
        LearnerEntry("rbfnn", "learn.rbfnn:RbfnnLearner", "the paper's per-point RBF networks (Eq. 22)",
                     fmu_method="rbfnn", fmu_options=RBFNN_FMU_OPTIONS, predict="learn.rbfnn:RbfnnLearner.predict"),
        LearnerEntry("ilc_uff", "learn.ilc:IlcLearner", "P-type ILC on the feedforward u_ff", fixed={"target": "u_ff"},
                     fmu_method="ilc_u_ff", fmu_options=ILC_FMU_OPTIONS, trial=False,
                     predict="learn.ilc:IlcLearner.predict"),
        LearnerEntry("ilc_reference", "learn.ilc:IlcLearner", "P-type ILC on the reference x_r",
                     fixed={"target": "x_r"}, fmu_method="ilc_x_r", fmu_options=ILC_FMU_OPTIONS,
                     predict="learn.ilc:IlcLearner.predict"),
        LearnerEntry("ilc_filtered", "learn.ilc_filtered:FilteredIlcLearner",
                     "filtered ILC (model inverse or gain and lead, with Q)", needs_model=True,
                     predict="learn.ilc_filtered:FilteredIlcLearner.predict"),
        LearnerEntry("ilc_norm_optimal", "learn.ilc_norm_optimal:NormOptimalIlcLearner", "norm-optimal ILC",
                     needs_model=True, predict="learn.ilc_norm_optimal:NormOptimalIlcLearner.predict"),
        LearnerEntry("ilc_constrained", "learn.ilc_constrained:ConstrainedIlcLearner",
                     "norm-optimal ILC within the stroke and rate limits (low, high [um], max_rate [um/s])",
                     needs_model=True, predict="learn.ilc_constrained:ConstrainedIlcLearner.predict"),
        LearnerEntry("ilc_cross", "learn.ilc_cross:CrossAxisIlcLearner",
                     "norm-optimal ILC across a scan's axes (an identified coupled model)", needs_model=True,
                     axes="across")):
    register_learner(_entry)

for _entry in (
        GeneratorEntry("identity", "wiring:identity_generator", "x_r = x_d: the stage's own controller",
                       per_axis=True, trial=True),
        GeneratorEntry("dnn", "wiring:dnn_generator", "the offline DNN, the closed loop's inverse",
                       prepares="inverse", per_axis=True, trial=True),
        GeneratorEntry("forward_dnn", "wiring:forward_dnn_generator",
                       "the Forward-DNN feedforward u_ff (the open-loop stage's inverse)", prepares="forward"),
        GeneratorEntry(FMU_GENERATOR, "wiring:fmu_generator", "a generator FMU (input x_d, output x_r)", trial=True),
        GeneratorEntry("linear_inverse", "wiring:linear_inverse_generator",
                       "the identified linear model inverted with preview", prepares="identified"),
        GeneratorEntry("reference", "transfer:reference_generator",
                       "a reference learnt on another task (generator_options.source), carried to this one",
                       prepares="identified", carries=True),
        GeneratorEntry("dnn_reference", "transfer:dnn_reference_generator",
                       "the DNN's reference plus what a learner found beyond it on another task (generator_options."
                       "source), carried", prepares="inverse", carries=True),
        GeneratorEntry("best_start", "transfer:best_start_generator",
                       "of the DNN and a reference learnt on another task (generator_options.source) carried over the "
                       "linear inverse or the DNN, the start the task's map predicts best (its DNN trained with "
                       "the source's run)", prepares=("inverse", "identified"), carries=True, learns_source=True)):
    register_generator(_entry)
del _entry
