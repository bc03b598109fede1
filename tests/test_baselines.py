"""The expert baselines of issue 19 on the real bundled stage: identification, model-based ILC,
convergence predictions, the linear inverse."""
import json

import numpy as np
import pytest

from reflearn import scenario
from reflearn.ident.model import load_model
from reflearn.tools.identify import identify

LINEAR = {"bw_Ad": 0.0, "bw_beta": 0.0, "bw_gamma": 0.0}      # the stage without its hysteresis


def _identify(tmp, parameters=None, duration=1.0):
    raw = {"run": {"name": "id"}, "plant": {"parameters": parameters or {}}, "identify": {"duration": duration}}
    return identify(scenario.parse(raw), tmp, plot=False)


@pytest.fixture(scope="module")
def nominal(fmus, tmp_path_factory):
    """The x_r -> x and u_ff -> x models of the default bundled stage (1 s identification run)."""
    out = tmp_path_factory.mktemp("ident")
    summary = _identify(out)
    return out, summary


def test_identify_recovers_bandwidth_and_delay(fmus, tmp_path):
    """The linear loop's design bandwidth (about 140 Hz: the stage's README's 130-140 Hz) and its
    1-sample computation delay, within 10 %."""
    s = _identify(tmp_path, LINEAR)["x_r"]
    assert s["bandwidth_hz"] == pytest.approx(140.0, rel=0.10)
    assert s["delay_samples"] == 1
    assert s["dc_gain"] == pytest.approx(1.0, abs=0.01)
    model = load_model(tmp_path / "x_r")
    assert model.sample_time == pytest.approx(1e-4) and model.input_unit == "um"
    assert json.loads((tmp_path / "identify.json").read_text())["channels"]["x_r"]["delay_samples"] == 1


def test_identified_fir_matches_measured_response(nominal):
    """With its hysteresis the loop is slower (the Bouc-Wen element lowers the small-signal gain):
    the FIR agrees with the nonparametric FRF where the coherence is high, and the delay stays 1."""
    out, s = nominal
    assert s["x_r"]["delay_samples"] == 1
    assert 80.0 < s["x_r"]["bandwidth_hz"] < 120.0
    data = np.load(out / "x_r.npz")
    f, g, coh = data["freqs"], data["response"], data["coherence"]
    band = (f > 20) & (f < 1000) & (coh > 0.95)
    fir = load_model(out / "x_r").response(f[band])
    assert band.sum() > 50
    rel = np.abs(fir - g[band]) / np.abs(g[band])
    assert np.median(rel) < 0.03 and np.max(rel) < 0.15
    assert abs(s["u_ff"]["dc_gain"]) < 0.5         # the PID's integrator rejects u_ff at DC


def _run(methods, tmp, iterations, duration=0.5):
    from reflearn.master import run_scenario
    from reflearn.results import RunFolder
    raw = {"run": {"name": "b", "iterations": iterations, "out": str(tmp / "run")},
           "trajectory": {"duration": duration}, "method": methods}
    root = run_scenario(scenario.parse(raw), quiet=True)
    return RunFolder(root).read_metrics().methods


def _errors(entry):
    return [m.e_rms for m in entry.iterations]


def test_norm_optimal_converges_fast_and_monotonically(nominal, tmp_path):
    out, _ = nominal
    methods = _run([{"name": "PID", "iterations": 1},
                    {"name": "NO", "learner": "ilc_norm_optimal", "learner_options": {"model": str(out / "x_r")}}],
                   tmp_path, 5)
    pid, e = _errors(methods["PID"])[0], _errors(methods["NO"])
    assert e[2] <= 0.10 * pid
    assert all(b <= a * 1.1 + 0.5e-3 for a, b in zip(e, e[1:]))    # non-increasing within the 2 nm noise
    assert e[-1] < 2 * 2e-3                                          # within 2x the noise floor
    assert methods["NO"].convergence["predicted"] == "converges"
    assert (tmp_path / "run" / "plots" / "learning_factor.png").exists()
    last = methods["NO"].iterations[-1]
    assert last.true.e_rms < 0.8 * last.e_rms          # at the floor the measured error is mostly noise
    assert "NO: predicted to converge" in (tmp_path / "run" / "report.md").read_text()


def test_filtered_ilc_through_u_ff_converges_where_p_type_does_not(nominal, tmp_path):
    out, _ = nominal
    methods = _run([{"name": "P", "learner": "ilc_uff", "learner_options": {"gain": 0.8, "lead": 2, "patience": 10}},
                    {"name": "F", "learner": "ilc_filtered", "learner_options": {
                        "model": str(out / "u_ff"), "target": "u_ff", "gain": 1.0, "beta": 1e-3}}], tmp_path, 5)
    p, f = _errors(methods["P"]), _errors(methods["F"])
    assert all(b < a for a, b in zip(f, f[1:]))         # monotonic (slow: |G| of u_ff -> x is small below 20 Hz)
    assert min(p) > 0.97 * p[0]                          # P-type through u_ff: fought by the integrator
    assert f[-1] < 0.95 * min(p)


@pytest.mark.parametrize("options", [{"l": "lead", "gain": 0.8, "lead": 2, "q_cutoff": 500.0},
                                     {"l": "inverse", "gain": 1.0},
                                     {"l": "lead", "gain": 2.5, "lead": 2, "q_cutoff": 500.0},
                                     {"l": "inverse", "gain": 2.5, "q_cutoff": 1000.0}])
def test_predicted_convergence_agrees_with_the_runs(nominal, tmp_path, options):
    """|Q(1 - L G)| < 1 from the identified model predicts whether the error shrinks on the plant."""
    out, _ = nominal
    methods = _run([{"name": "F", "learner": "ilc_filtered",
                     "learner_options": {"model": str(out / "x_r"), "patience": 10, **options}}], tmp_path, 4)
    predicted = methods["F"].convergence["predicted"]
    e = _errors(methods["F"])
    assert predicted == ("converges" if options["gain"] < 2 else "diverges")
    assert (e[-1] < 0.5 * e[0]) == (predicted == "converges")


def test_lifted_solver_handles_100k_samples_without_a_dense_matrix(nominal):
    from reflearn.ident.lifted import LiftedModel
    out, _ = nominal
    n = 100_000
    lifted = LiftedModel(load_model(out / "x_r"), n)
    target = np.sin(np.linspace(0, 40 * np.pi, n)) * np.hanning(n)
    u = lifted.inverse(target, 0.01)
    err = lifted.apply(u) - target
    assert np.sqrt(np.mean(err ** 2)) < 0.05 * np.sqrt(np.mean(target ** 2))
    v = np.random.default_rng(0).standard_normal(n)
    w = np.random.default_rng(1).standard_normal(n)
    assert np.dot(lifted.apply(v), w) == pytest.approx(np.dot(v, lifted.adjoint(w)), rel=1e-9)


def test_the_lifted_solver_takes_a_near_solution_and_refuses_a_far_one(nominal):
    """CG stopping just short of its rtol (as norm-optimal ILC with s = 0.005 on the Ki = 3000 stage did:
    2.3e-6 against 1e-6) is a usable update; one far from it raises, naming the residual."""
    from reflearn.ident.lifted import ACCEPT, LiftedModel
    out, _ = nominal
    lifted = LiftedModel(load_model(out / "x_r"), 4000)
    rhs = lifted.adjoint(np.sin(np.linspace(0, 20 * np.pi, 4000)))
    u = lifted.solve(rhs, 1e-3, rtol=1e-30, maxiter=300)
    residual = np.linalg.norm(lifted.adjoint(lifted.apply(u)) + 1e-3 * u - rhs) / np.linalg.norm(rhs)
    assert residual <= ACCEPT
    with pytest.raises(RuntimeError, match=r"did not converge in 2 iterations \(relative residual"):
        lifted.solve(rhs, 1e-3, rtol=1e-12, maxiter=2)


def test_linear_inverse_generator_beats_the_pid(nominal, tmp_path):
    out, _ = nominal
    methods = _run([{"name": "PID"}, {"name": "LI", "generator": "linear_inverse", "model": str(out / "x_r")}],
                   tmp_path, 1)
    assert _errors(methods["LI"])[0] < 0.3 * _errors(methods["PID"])[0]


def _loop(learner, plant, t, x_d, iterations, bounds=None):
    """Trials on the plant; with `bounds`, every commanded x_r is checked and then clipped to them
    (Bounds.repair): the "clip the unconstrained ILC" baseline. Returns (e_rms per trial, worst
    violation of a commanded x_r [um])."""
    from reflearn.metrics import tracking_metrics
    from reflearn.roles import Command, IterationRecord
    command, errors, worst = learner.start(t, x_d, Command(x_d.copy())), [], 0.0
    for j in range(1, iterations + 1):
        worst = max(worst, bounds.violation(command.x_r))
        x_r = bounds.repair(command.x_r)
        x = plant.simulate({"x_r": x_r})["x"]
        m = tracking_metrics(x, x_d)
        errors.append(m["e_rms"])
        command = learner.update(IterationRecord(j, t, x_d, x_r, None, x, m))
    return errors, worst


def test_constrained_ilc_stays_inside_its_bounds_and_beats_clipping(nominal):
    from reflearn.fmi.component import FmuComponent, VariableMap
    from reflearn.fmi import build as fmubuild
    from reflearn.learn.bounds import Bounds
    from reflearn.learn.ilc_constrained import ConstrainedIlcLearner
    from reflearn.learn.ilc_norm_optimal import NormOptimalIlcLearner
    from reflearn.trajectories import NurbsSpec, random_nurbs
    out, _ = nominal
    plant = FmuComponent(fmubuild.fmu_path("PiezoStage", 2), VariableMap({}))
    ts = plant.step
    t, x_d = random_nurbs(NurbsSpec(seed=1000, duration=0.5, sample_time=ts))
    rate = 0.95 * np.max(np.abs(np.diff(x_d))) / ts               # [um/s]: active where x_d is fastest
    bounds = Bounds(np.min(x_d) - 0.2, np.max(x_d) + 0.01, rate * ts)  # active at the peaks and the rest
    free, _ = _loop(NormOptimalIlcLearner(ts, out / "x_r"), plant, t, x_d, 4, Bounds(-1e9, 1e9, 1e9))
    clipped, clip_worst = _loop(NormOptimalIlcLearner(ts, out / "x_r"), plant, t, x_d, 4, bounds)
    constrained, worst = _loop(ConstrainedIlcLearner(ts, out / "x_r", bounds.low, bounds.high, rate),
                               plant, t, x_d, 4, bounds)
    plant.close()
    assert clip_worst > 0.0                          # the bounds are active: the free ILC leaves them
    assert worst < 1e-12                             # the constrained one never does (to rounding of diff)
    assert constrained[-1] <= clipped[-1] * 1.001
    assert free[-1] < constrained[-1]                # and the bounds cost accuracy (they are real)


def test_predict_convergence_script_names_each_learner_and_its_verdict(nominal, tmp_path):
    """scripts/predict_convergence.py (docs/results.md's command for the stage table) on the nominal model."""
    import subprocess
    import sys
    from pathlib import Path
    out, _ = nominal
    scen = tmp_path / "s.toml"
    scen.write_text(f"""[run]\nname = "p"\n
[[method]]\nname = "P"\nlearner = "ilc_reference"\nlearner_options = {{gain = 0.8, lead = 2}}\n
[[method]]\nname = "NO"\nlearner = "ilc_norm_optimal"\nlearner_options = {{model = "{out / 'x_r'}"}}\n""")
    script = Path(__file__).resolve().parents[1] / "scripts" / "predict_convergence.py"
    proc = subprocess.run([sys.executable, str(script), str(scen), str(out / "x_r")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.splitlines()
    assert len(lines) == 2 and lines[0].startswith("P on") and "predicted to diverge" in lines[0]
    assert lines[1].startswith("NO on") and "predicted to converge" in lines[1]
