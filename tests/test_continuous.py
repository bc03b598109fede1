"""Continuous operation (run.reset = false): one plant instance runs a method's iterations back to back,
its state carried over, with a minimum-jerk return move between iterations of a task that does not end where
it starts; the real PiezoStage FMUs throughout."""
import json

import numpy as np
import pytest

from reflearn import scenario
from reflearn.continuous import minimum_jerk, return_move, task_join_error
from reflearn.fmi.component import FmuComponent, FmuError
from reflearn.master import run_scenario
from reflearn.results import RunFolder
from reflearn.roles import Command
from reflearn.scenario import ScenarioError

RUN = """
[run]
name = "c"
iterations = 3
out = "{out}"
{run}
[plant]
fmu = "bundled:PiezoStage"
[trajectory]
{trajectory}
[[method]]
name = "PID"
[[method]]
name = "Online-RBFNN"
learner = "rbfnn"
"""
NURBS = 'kind = "nurbs"\nseed = 1000\nduration = 0.5'
SINE = 'kind = "sine"\nwave = { frequency = 100.0, amplitude = 10.0, periods = 5 }'


def _run(root, out, run="", trajectory=NURBS):
    path = root / f"{out}.toml"
    path.write_text(RUN.format(out=out, run=run, trajectory=trajectory))
    return run_scenario(scenario.load(str(path)), quiet=True)


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("per_step", [False, True], ids=["c_stepper", "python_loop"])
def test_a_started_then_continued_run_is_one_run(fmus, version, per_step):
    """start + continue gives, sample by sample, what one run of both halves gives: nothing is reset between."""
    plant = FmuComponent(fmus[version], per_step=per_step)
    u = 30 + 20 * np.sin(2 * np.pi * 50 * np.arange(4000) * 1e-4)
    whole = plant.simulate({"x_r": u})["x"]
    first = plant.simulate({"x_r": u[:1500]}, mode="start")["x"]
    assert plant.elapsed == 1500
    rest = plant.simulate({"x_r": u[1500:]}, mode="continue")["x"]
    assert plant.elapsed == 4000
    assert np.array_equal(np.r_[first, rest], whole)
    plant.simulate({"x_r": u})             # a reset run ends the stream
    with pytest.raises(FmuError, match="nothing to continue"):
        plant.simulate({"x_r": u}, mode="continue")
    plant.simulate({"x_r": u[:10]}, mode="start")
    with pytest.raises(FmuError, match="cannot be changed in a continued run"):
        plant.simulate({"x_r": u[:10]}, mode="continue", overrides={"noise_seed": 3})
    plant.close()


def test_the_return_move_is_minimum_jerk_between_the_last_and_the_first_value():
    move = minimum_jerk(5.0, 1.0, 99)
    assert len(move) == 99 and move[0] < 5.0 and move[-1] > 1.0 and np.all(np.diff(move) < 0)
    assert move[49] == pytest.approx(3.0)        # the middle, s = 1/2
    assert move[0] == pytest.approx(5.0 - 4.0 * (10 - 15 * 0.01 + 6 * 1e-4) * 1e-6)
    two = minimum_jerk([0.0, 10.0], [4.0, 6.0], 9)          # one row per axis
    assert two.shape == (9, 2) and two[4] == pytest.approx([2.0, 8.0])
    back = return_move(Command(np.array([1.0, 2.0, 3.0]), np.array([0.5, 0.0, 0.1])), 4)
    assert back.x_r[0] < 3.0 and back.x_r[-1] > 1.0 and np.array_equal(back.u_ff, np.full(4, 0.5))


def test_a_task_that_does_not_end_where_it_starts_needs_a_return_time(fmus, in_tmp):
    x = np.r_[np.linspace(0, 10, 50), np.full(50, 10.0)]
    assert "jump by 10 um" in task_join_error(x, 0) and task_join_error(x, 5) is None
    assert task_join_error(np.sin(np.linspace(0, 2 * np.pi, 100, endpoint=False)), 0) is None
    t = np.arange(2000) * 1e-4       # a move from 0 to 20 um and a rest there: it ends away from its start
    (in_tmp / "step.csv").write_text("time,x_d\n" + "\n".join(f"{a:.6f},{20 * min(a / 0.1, 1.0):.9f}" for a in t))
    csv = 'kind = "csv"\nfile = "step.csv"'
    with pytest.raises(ScenarioError, match=r"run.return_time.*jump by 20 um"):
        _run(in_tmp, "jump", "reset = false", csv)
    with pytest.raises(ScenarioError, match=r"run.return_time.*only for a continuous run"):
        _run(in_tmp, "both", "return_time = 0.01")
    root = _run(in_tmp, "back", "reset = false\nreturn_time = 0.02", csv)   # 200 samples back from 20 um to 0
    e = [i["e_rms"] for i in json.loads((root / "metrics.json").read_text())["methods"]["Online-RBFNN"]["iterations"]]
    assert e[2] < 0.3 * e[0], e


def test_a_continuous_run_carries_the_stage_state_and_still_learns(fmus, in_tmp):
    """Iteration 1 is the reset run's (same start, same noise seed); from iteration 2 the PID's error differs
    (hysteresis, creep and the noise stream carried), the learner still converges, and the return move is not
    scored: every iteration file holds the task's samples only."""
    reset = _run(in_tmp, "reset")
    cont = _run(in_tmp, "cont", "reset = false\nreturn_time = 0.05")
    a, b = RunFolder(reset), RunFolder(cont)
    assert np.array_equal(a.read_iteration("PID", 1)["x"], b.read_iteration("PID", 1)["x"])
    x2a, x2b = a.read_iteration("PID", 2)["x"], b.read_iteration("PID", 2)["x"]
    assert len(x2b) == len(x2a) and np.max(np.abs(x2a - x2b)) > 1e-3
    e = [i["e_rms"] for i in json.loads((cont / "metrics.json").read_text())["methods"]["Online-RBFNN"]["iterations"]]
    assert e[2] < 0.2 * e[0], e
    assert json.loads((cont / "scenario.json").read_text())["run"]["reset"] is False
    assert "never reset; each method's iterations ran back to back, with a 0.05 s return move" in \
        (cont / "report.md").read_text() and "never reset" not in (reset / "report.md").read_text()


def test_a_periodic_task_runs_its_periods_back_to_back(fmus, in_tmp):
    """A sine needs no return move: the next iteration's first sample follows the last at once; the PID's
    iterations 2 and 3 agree (the stage in its periodic steady state) where iteration 1 started from rest."""
    root = _run(in_tmp, "sine", "reset = false", SINE)
    e = [i["e_rms"] for i in json.loads((root / "metrics.json").read_text())["methods"]["PID"]["iterations"]]
    assert abs(e[2] / e[1] - 1) < 1e-3 and abs(e[1] / e[0] - 1) > 1e-3, e


def _taps_model(taps, step=1e-4):
    from reflearn.ident.model import FirModel
    return FirModel(taps=np.asarray(taps, float), sample_time=step, input="x_r", output="x")


def test_the_back_to_back_forms_are_the_steady_state_of_trials_played_one_after_another():
    """The periodic lifted model (with or without a return move between trials) and the circular Q are what
    the Toeplitz model and the forward-backward filter give in the middle of many trials played back to back;
    H d (carried) is the part of the response to d (and its return move) that falls into the next trial."""
    from reflearn.ident.lifted import LiftedModel
    from reflearn.learn.ilc_norm_optimal import NormOptimalIlcLearner
    from reflearn.signals import zero_phase_lowpass
    rng = np.random.default_rng(3)
    taps = np.exp(-np.arange(60) / 12.0) * rng.normal(1, 0.2, 60)
    n, u, y = 200, rng.normal(size=200), rng.normal(size=200)
    circ, toeplitz = LiftedModel(_taps_model(taps), n, periodic=True), LiftedModel(_taps_model(taps), 5 * n)
    assert np.allclose(circ.apply(u), toeplitz.apply(np.tile(u, 5))[3 * n:4 * n])
    assert np.dot(circ.apply(u), y) == pytest.approx(np.dot(u, circ.adjoint(y)))
    assert np.allclose(zero_phase_lowpass(u, 800.0, 1e-4, periodic=True),
                       zero_phase_lowpass(np.tile(u, 7), 800.0, 1e-4)[3 * n:4 * n], atol=1e-12)
    learner = NormOptimalIlcLearner(1e-4, _taps_model(taps), q_cutoff=0.0)
    learner.back_to_back = 0
    after = np.convolve(taps, np.r_[u, np.zeros(n)])[n:2 * n]          # d's response in the next trial
    assert np.allclose(learner.carried(u), after)
    # with a return move of g samples between the trials: u, the move back, u, the move back, ...
    g = 37
    gapped = LiftedModel(_taps_model(taps), n, periodic=True, gap=g)
    cycle = np.r_[u, return_move(Command(u), g).x_r]
    assert np.allclose(gapped.apply(u), LiftedModel(_taps_model(taps), 5 * (n + g)).apply(np.tile(cycle, 5))
                       [3 * (n + g):3 * (n + g) + n])
    assert np.dot(gapped.apply(u), y) == pytest.approx(np.dot(u, gapped.adjoint(y)))
    learner.back_to_back = g
    after = np.convolve(taps, np.r_[cycle, np.zeros(n)])[n + g:2 * n + g]
    assert np.allclose(learner.carried(u), after)
    held = LiftedModel(_taps_model(taps), n, periodic=True, gap=g, hold=True)     # u_ff: held at its first value
    cycle = np.r_[u, np.full(g, u[0])]
    assert np.allclose(held.apply(u), LiftedModel(_taps_model(taps), 5 * (n + g)).apply(np.tile(cycle, 5))
                       [3 * (n + g):3 * (n + g) + n])
    assert np.dot(held.apply(u), y) == pytest.approx(np.dot(u, held.adjoint(y)))


STEADY = 'kind = "triangle"\nwave = { frequency = 100.0, amplitude = 10.0, periods = 4, steady = true }'
COMBINED = '[[method]]\nname = "Combined"\ngenerator = "linear_inverse"\nlearner = "ilc_norm_optimal"\n'


def test_a_steady_scan_never_reset_is_learnt_to_the_noise_floor(fmus, in_tmp):
    """A 100 Hz triangle scan in its steady state, 4 periods a trial, back to back on the hysteretic, noisy stage:
    the combined method reaches the noise floor's order (the back-to-back forms; measured 2.6 nm at trial 8, the
    floor 2 nm). The trial-from-rest forms stall here: measured 21.6 nm at trial 8 (back_to_back forced off)."""
    path = in_tmp / "steady.toml"
    path.write_text(f'[run]\nname = "s"\niterations = 8\nreset = false\n[plant]\nfmu = "bundled:PiezoStage"\n'
                    f'[trajectory]\n{STEADY}\n{COMBINED}')
    root = run_scenario(scenario.load(str(path)), quiet=True)
    m = json.loads((root / "metrics.json").read_text())
    e = [i["e_rms"] for i in m["methods"]["Combined"]["iterations"]]
    assert m["methods"]["Combined"]["status"] == "done" and e[-1] < 2.5 * m["noise_floor_rms"], e


def test_an_iteration_of_several_cycles_learns_from_their_mean(fmus, in_tmp):
    """run.cycles = 3 after one settling cycle: each iteration plays its command 5 times on the running stage;
    the file and e_rms are the mean of the last 3 (what the learner sees), e_rms_cycle the last cycle's,
    noisier; cycles in a run with resets are refused by name."""
    root = _run(in_tmp, "cyc", "reset = false\ncycles = 3\nsettle_cycles = 1", SINE)
    rows = json.loads((root / "metrics.json").read_text())["methods"]["PID"]["iterations"]
    assert all(r["e_rms_cycle"] != r["e_rms"] for r in rows)
    sig = RunFolder(root).read_iteration("PID", 2)
    e = np.sqrt(np.mean((sig["x"] - sig["x_d"]) ** 2))
    assert e == pytest.approx(rows[1]["e_rms"], rel=1e-6)
    one = _run(in_tmp, "one", "reset = false", SINE)      # the same stage, one cycle an iteration
    x1 = RunFolder(one).read_iteration("PID", 1)["x"]
    assert np.max(np.abs(RunFolder(root).read_iteration("PID", 1)["x"] - x1)) > 1e-6    # a mean, not cycle 1
    with pytest.raises(ScenarioError, match=r"run.cycles.*only for a continuous run"):
        _run(in_tmp, "bad", "cycles = 2")
    from reflearn.export import system as system_export
    from reflearn.export.reference import ExportError
    with pytest.raises(ExportError, match=r"run.cycles = 3.*mean of several cycles"):
        system_export.export_learning_system(root, "osp", in_tmp / "osp", method="Online-RBFNN")


def test_a_return_time_off_the_sample_grid_is_refused(fmus, in_tmp):
    with pytest.raises(ScenarioError, match=r"run.return_time.*0.00015 s is not a whole number"):
        _run(in_tmp, "off", "reset = false\nreturn_time = 0.00015")
    with pytest.raises(ScenarioError, match=r"run.return_time.*not a whole number"):
        _run(in_tmp, "tiny", "reset = false\nreturn_time = 0.00001")


def test_a_stream_continues_from_its_serialized_state_in_another_process(fmus):
    """get_state after a start, set_state into a fresh isolated plant (its FMU in a child process, as a vendor's
    runs), then continue: the same samples as one stream that was never interrupted."""
    from reflearn.fmi.isolation import IsolatedFmu
    u = 30 + 20 * np.sin(2 * np.pi * 50 * np.arange(3000) * 1e-4)
    one = FmuComponent(fmus[2])
    whole = np.r_[one.simulate({"x_r": u[:1000]}, mode="start")["x"],
                  one.simulate({"x_r": u[1000:]}, mode="continue")["x"]]
    one.close()
    first = IsolatedFmu(fmus[2])
    head = first.simulate({"x_r": u[:1000]}, mode="start")["x"]
    data, steps = first.get_state()
    first.close()
    second = IsolatedFmu(fmus[2])
    second.set_state(data, steps)
    tail = second.simulate({"x_r": u[1000:]}, mode="continue")["x"]
    second.close()
    assert steps == 1000 and np.array_equal(np.r_[head, tail], whole)
