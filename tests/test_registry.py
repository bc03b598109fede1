"""The registry of learners and generators (reflearn.registry) and the one learning loop (reflearn.loop).

A small learner defined in this module is registered from here and runs through `reflearn run`'s master,
through `reflearn trial` on a simulated stage, and through the learner contract suite that every
registered learner passes: start / update / state / resume bit-identical after a checkpoint round trip,
one learner per axis of a scan, and bad options refused in one line that names the key.
"""
import ast
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from reflearn import checkpoint, registry, scenario
from reflearn.master import run_scenario
from reflearn.results import MethodResult, RunFolder
from reflearn.roles import Command, IterationRecord
from reflearn.scenario import ScenarioError
from reflearn.trial import session
from reflearn.wiring import ensure_identified, make_learner, make_plant

REPO = Path(__file__).resolve().parents[1]
PKG = REPO / "python" / "reflearn"
sys.path.insert(0, str(REPO / "scripts"))
from simulated_stage import play  # noqa: E402


class PLearner:
    """x_r(j+1) = x_r(j) - gain (x(j) - x_d): the smallest learner there is (P-type, no filter)."""

    def __init__(self, sample_time: float, gain: float = 0.5):
        if not 0 < gain < 2:
            raise ValueError(f"gain = {gain}: expected 0 < gain < 2")
        self.gain = gain

    def start(self, t, x_d, first):
        return Command(np.array(first.x_r, float))

    def update(self, record: IterationRecord):
        return Command(record.x_r - self.gain * (record.x - record.x_d))

    def state(self) -> dict:
        return {}

    def set_state(self, state: dict) -> None:
        pass


@pytest.fixture
def p_learner():
    entry = registry.register_learner(registry.LearnerEntry("test_p", PLearner, "P-type, from tests/test_registry.py"))
    yield entry
    registry.unregister_learner("test_p")


# the task and the method, the same in the run and in the trial scenario
TASK = """[trajectory]
seed = 1000
duration = 0.3
[[method]]
name = "P"
learner = "{learner}"
learner_options = {{ gain = 0.6 }}
"""
SCENARIO = """
[run]
name = "reg"
iterations = 4
out = "{out}"
""" + TASK.replace("{learner}", "test_p")


def test_a_learner_registered_from_a_test_module_runs_through_run(p_learner, tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO.format(out=tmp_path / "run"))
    root = run_scenario(scenario.load(path), file=path, quiet=True)
    e = [it["e_rms"] for it in json.loads((root / "metrics.json").read_text())["methods"]["P"]["iterations"]]
    assert len(e) == 4 and e[3] < 0.5 * e[0], e
    assert "test_p" in scenario.key_table()          # the key table lists what is registered


def test_an_unregistered_learner_is_refused_naming_the_key(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO.format(out=tmp_path / "run"))
    with pytest.raises(ScenarioError, match=r"method\[0\]\.learner.*test_p"):
        scenario.load(path)


TRIAL = """
[run]
name = "reg_trial"
[trial]
sample_time = 1e-4
table_resolution = 1e-5
trigger_window = 0.005
[trial.recording]
time = {{ name = "t", unit = "s" }}
x = {{ name = "pos", unit = "m" }}
x_r = {{ name = "target", unit = "m" }}
u = {{ name = "volt", unit = "V" }}
[trial.limits]
stroke = [-20.0, 80.0]
max_rate = 5000.0
""" + TASK


def test_run_and_trial_give_the_same_iterations_through_the_one_loop(p_learner, tmp_path, capsys):
    """The registered learner, once in `reflearn run` (the master stepping the PiezoStage FMU) and once in
    `reflearn trial` (the same FMU played from tables by fmpy outside reflearn, its recording read back):
    the same learning loop gives the same e_rms per iteration, to the trial's sampling and resampling."""
    run_path = tmp_path / "run.toml"
    run_path.write_text(SCENARIO.format(out=tmp_path / "run"))
    root = run_scenario(scenario.load(run_path), file=run_path, quiet=True)
    run_e = [it["e_rms"] for it in json.loads((root / "metrics.json").read_text())["methods"]["P"]["iterations"]]
    trial_path = tmp_path / "trial.toml"
    trial_path.write_text(TRIAL.format(learner="test_p"))
    out = tmp_path / "trials"
    assert session.start(trial_path, out) == 0
    for j in range(1, 5):
        rec = play(out / "P" / f"reference_{j:03d}.txt", j, tmp_path / f"rec_{j}.csv")
        assert session.update(out, rec) == 0
    trial_e = [it["e_rms"] for it in json.loads((out / "metrics.json").read_text())["methods"]["P"]["iterations"]]
    assert len(trial_e) == len(run_e) == 4
    rel = [abs(a / b - 1) for a, b in zip(trial_e, run_e)]
    assert max(rel) < 0.02, (run_e, trial_e)


def test_a_learner_that_cannot_learn_from_trials_is_refused_by_trial_start(tmp_path):
    path = tmp_path / "trial.toml"
    path.write_text(TRIAL.format(learner="ilc_uff").replace("learner_options = { gain = 0.6 }", ""))
    with pytest.raises(ScenarioError, match=r"method\[0\]\.learner: ilc_uff .* x_r only"):
        session.start(path, tmp_path / "out")


# ---------------- one place names each learner and generator ----------------

def _named_in_comparisons(tree):
    """String constants compared with a method's learner or generator (m.learner == "x", m["generator"] in
    ("a", "b")): the tables kept in step by hand that the registry replaces."""
    def is_kind(node):
        return (isinstance(node, ast.Attribute) and node.attr in ("learner", "generator")) or (
            isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant)
            and node.slice.value in ("learner", "generator"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare) and any(is_kind(n) for n in [node.left, *node.comparators]):
            for side in [node.left, *node.comparators]:
                for c in ast.walk(side):
                    if isinstance(c, ast.Constant) and isinstance(c.value, str):
                        yield c


def test_one_place_names_each_learner_and_generator():
    """No module but the registry compares a method's learner or generator with a name (the "fmu" learner
    and the "none" learner are the registry's own constants too)."""
    names = set(registry.LEARNERS) | set(registry.GENERATORS) | {registry.NO_LEARNER, registry.FMU_LEARNER}
    found = []
    for path in sorted(PKG.rglob("*.py")):
        rel = str(path.relative_to(PKG))
        if rel == "registry.py":
            continue
        found += [f"{rel}:{c.lineno} {c.value!r}" for c in _named_in_comparisons(ast.parse(path.read_text()))
                  if c.value in names]
    assert not found, found
    assert len(registry.LEARNERS) == 7 and len(registry.GENERATORS) == 8


def test_the_naming_check_finds_a_table_kept_by_hand():
    planted = ast.parse('if method.learner in ("rbfnn", "ilc_uff"):\n    pass\nok = m["generator"] == "dnn"\n')
    assert sorted(c.value for c in _named_in_comparisons(planted) if c.value != "generator") == ["dnn", "ilc_uff", "rbfnn"]


# ---------------- the learner contract suite ----------------

@pytest.fixture(scope="module")
def stage(fmus, tmp_path_factory):
    """The bundled PiezoStage, a short task on it, and an identified model for the model-based learners."""
    from reflearn.wiring import make_trajectory
    root = tmp_path_factory.mktemp("contract")
    path = root / "s.toml"
    path.write_text('[run]\nname = "c"\n[trajectory]\nseed = 1000\nduration = 0.3\n[identify]\nduration = 0.5\n')
    resolved = scenario.load(path)
    plant = make_plant(resolved.plant)
    t, x_d = make_trajectory(resolved.trajectory, plant.step)
    model = ensure_identified(str(root / "model" / "x_r"), resolved, plant)
    yield plant, t, x_d, model, root
    plant.close()


# options a learner cannot do without (the stroke and rate limits of the constrained ILC)
REQUIRED = {"ilc_constrained": {"low": -5.0, "high": 70.0, "max_rate": 5000.0}}


def _options(entry, model):
    return {**({"model": model} if entry.needs_model else {}), **REQUIRED.get(entry.name, {})}


def _method(entry, options):
    return scenario.MethodSpec(name=f"m_{entry.name}", learner=entry.name, learner_options=options)


def _updates(learner, plant, t, x_d, command, start_j, n):
    """n iterations on the plant from `command` (iteration start_j first): the commands they give."""
    out = []
    for j in range(start_j, start_j + n):
        x = plant.simulate({"x_r": command.x_r, **({} if command.u_ff is None else {"u_ff": command.u_ff})})["x"]
        e = x - x_d
        m = {"e_rms": float(np.sqrt(np.mean(e ** 2))), "e_max": float(np.max(np.abs(e)))}
        command = learner.update(IterationRecord(j, t, x_d, command.x_r, command.u_ff, x, m))
        out.append(command)
    return out


def _single_axis_learners():
    return [e for e in registry.LEARNERS.values() if e.axes == "per_axis"]


@pytest.mark.parametrize("name", [e.name for e in _single_axis_learners()] + ["test_p"])
def test_contract_resume_after_a_checkpoint_is_bit_identical(name, stage, p_learner, tmp_path):
    plant, t, x_d, model, _ = stage
    entry = registry.learner(name)
    method = _method(entry, _options(entry, model))
    straight = make_learner(method, plant.step, "<test>")
    first = straight.start(t, x_d, Command(np.array(x_d)))
    want = _updates(straight, plant, t, x_d, first, 1, 3)
    # the same method killed after iteration 1: its checkpoint written and read back, a new learner resumed
    before = make_learner(method, plant.step, "<test>")
    c1 = _updates(before, plant, t, x_d, before.start(t, x_d, Command(np.array(x_d))), 1, 1)[0]
    folder = RunFolder(tmp_path)
    checkpoint.save(folder, method.name, 1, MethodResult(), before.state(), c1, (1, {"e_rms": 1.0}, c1))
    saved = checkpoint.load(folder, method.name)
    after = make_learner(method, plant.step, "<test>")
    after.set_state(saved["learner"])
    got = [c1] + _updates(after, plant, t, x_d, saved["command"], 2, 2)
    for w, g in zip(want, got):
        assert np.array_equal(w.x_r, g.x_r) and (w.u_ff is None) == (g.u_ff is None)
        if w.u_ff is not None:
            assert np.array_equal(w.u_ff, g.u_ff)


@pytest.mark.parametrize("name", [e.name for e in _single_axis_learners() if not e.needs_model] + ["test_p"])
def test_contract_one_learner_per_axis_of_a_scan(name, p_learner):
    """On a scan each axis gets its own learner: axis y's command is what the same learner alone makes of y."""
    from reflearn.axes import XY
    entry = registry.learner(name)
    method = _method(entry, {})
    n = 400
    t = np.arange(n) * 1e-4
    x_d = np.stack([10 * np.sin(2 * np.pi * 20 * t), 5 * np.cos(2 * np.pi * 30 * t)], axis=1)
    x = 0.9 * x_d + 0.1
    both = make_learner(method, 1e-4, "<test>", XY)
    first = both.start(t, x_d, Command(x_d.copy()))
    m = {"e_rms": 1.0, "e_max": 1.0}
    nxt = both.update(IterationRecord(1, t, x_d, first.x_r, first.u_ff, x, {**m, "axes": {"x": m, "y": m}}))
    for k in range(2):
        one = make_learner(method, 1e-4, "<test>")
        f1 = one.start(t, x_d[:, k], Command(x_d[:, k].copy()))
        n1 = one.update(IterationRecord(1, t, x_d[:, k], f1.x_r, f1.u_ff, x[:, k], m))
        assert np.array_equal(nxt.x_r[:, k], n1.x_r)


@pytest.mark.parametrize("name", sorted(registry.LEARNERS) + ["test_p"])
def test_contract_a_bad_option_is_refused_in_one_line_naming_the_key(name, p_learner, stage):
    plant, _, _, model, root = stage
    entry = registry.learner(name)
    options = {**_options(entry, str(root / "coupled") if entry.axes == "across" else model), "no_such_option": 1}
    with pytest.raises(ScenarioError) as e:
        make_learner(_method(entry, options), plant.step, "s.toml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("s.toml: method.learner_options") and "no_such_option" in msg, msg


def test_a_registered_name_cannot_be_taken_twice(p_learner):
    with pytest.raises(ValueError, match="test_p"):
        registry.register_learner(registry.LearnerEntry("test_p", PLearner, "again"))
    with pytest.raises(ValueError, match="none"):
        registry.register_learner(registry.LearnerEntry("none", PLearner, "the no-learner"))
