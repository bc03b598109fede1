"""The online learners on a loop with a resonance (issue 26): the bundled PiezoStage with the stiffer servo
(plant.parameters.Ki = 3000: a +21 dB peak at 1.83 kHz, where the phase of the RBFNN's L G passes 90 degrees).
Real FMUs through the master; the predictions are |Q(1 - L G)| of the loop identified on the same stage.

Measured with the main job's task (NURBS seed 1000, 2 s; e_rms in nm per iteration):
- the RBFNN without its robustness filter (q_cutoff = 0, the law before issue 26) drifts: 131.8 55.9 57.6
  54.8 55.7 62.2 62.7 ... 122.0 at iteration 31; the guard now stops it at iteration 7, three after its best;
- with the filter (q_cutoff = 1500 Hz, the default) it stays between 47.7 and 58.5 nm over 31 iterations:
  sensor noise excites the resonance (the same reference gives 51.0-57.5 nm for five noise seeds), which no
  learner of a repeated task can remove;
- on the nominal stage both reach 2.05-2.09 nm (the 2 nm noise floor) by iteration 6;
- the norm-optimal ILC with its automatic Q (215 Hz here), from x_r = x_d or after the linear inverse (the
  combined method): 54.6 nm at iteration 2, then 48.6-57.8 nm, as the RBFNN.
"""
import json

import numpy as np
import pytest

from reflearn import scenario
from reflearn.learn.guard import DivergenceGuard
from reflearn.roles import LearningStopped

ITERS = 15
STIFF = """
[run]
name = "stiff"
iterations = {iters}
out = "{out}"
[plant]
fmu = "bundled:PiezoStage"
parameters = {{ Ki = 3000.0 }}
[trajectory]
seed = 1000
duration = 2.0
"""


def best_and_stop(entry):
    """(iteration of the lowest e_rms, iterations run)."""
    e = [it["e_rms"] for it in entry["iterations"]]
    return int(np.argmin(e)) + 1, len(e)


@pytest.fixture(scope="module")
def stiff_run(fmus, tmp_path_factory):
    """One run on the stiffer stage: the RBFNN with its default filter, without it (also as the C learner FMU),
    the P-type ILC, and the norm-optimal ILC with its automatic Q from x_d and after the linear inverse (the
    combined method); the Python ones name the loop identified on this stage for their prediction."""
    from reflearn.ident.experiment import identify_plant
    from reflearn.master import run_scenario
    from reflearn.wiring import make_plant
    root = tmp_path_factory.mktemp("stiff")
    model = root / "ident" / "x_r"
    stage = scenario.parse({"run": {"name": "ident"}, "plant": {"fmu": "bundled:PiezoStage",
                                                                  "parameters": {"Ki": 3000.0}}})
    plant = make_plant(stage.plant)
    try:
        identify_plant(plant, stage, model.parent)
    finally:
        plant.close()
    methods = f"""
[[method]]
name = "RBFNN"
learner = "rbfnn"
learner_options = {{ model = "{model}" }}
[[method]]
name = "RBFNN, no Q"
learner = "rbfnn"
learner_options = {{ model = "{model}", q_cutoff = 0.0 }}
[[method]]
name = "C, no Q"
learner = "fmu"
learner_options = {{ q_cutoff = 0.0 }}
[[method]]
name = "P-type"
learner = "ilc_reference"
learner_options = {{ model = "{model}" }}
[[method]]
name = "NO-ILC"
learner = "ilc_norm_optimal"
learner_options = {{ model = "{model}" }}
[[method]]
name = "Combined"
generator = "linear_inverse"
model = "{model}"
learner = "ilc_norm_optimal"
learner_options = {{ model = "{model}" }}
"""
    path = root / "s.toml"
    path.write_text(STIFF.format(iters=ITERS, out=root / "run") + methods)
    out = run_scenario(scenario.load(path), file=path, quiet=True)
    return json.loads((out / "metrics.json").read_text()), out


def test_the_rbfnn_with_its_filter_does_not_drift_on_the_stiffer_servo_as_predicted(stiff_run):
    m, out = stiff_run
    entry = m["methods"]["RBFNN"]
    assert entry["convergence"]["predicted"] == "converges" and entry["convergence"]["max_factor"] < 0.97
    assert entry["status"] == "done" and len(entry["iterations"]) == ITERS
    e = [it["e_rms"] for it in entry["iterations"]]
    assert e[-1] <= 1.2 * min(e), e
    assert max(e[3:]) < 0.5 * e[0]                    # it learned, then stayed (no growth to the end)
    assert "RBFNN: predicted to converge" in (out / "report.md").read_text()


def test_without_the_filter_it_is_predicted_to_diverge_and_the_guard_stops_it_within_3_of_its_best(stiff_run):
    m, out = stiff_run
    entry = m["methods"]["RBFNN, no Q"]
    c = entry["convergence"]
    assert c["predicted"] == "diverges" and 1.01 < c["max_factor"] < 1.1 and 1700 < c["at_hz"] < 1950
    assert entry["status"] == "stopped" and "drifted" in entry["message"]
    best, ran = best_and_stop(entry)
    assert ran - best <= 3 and entry["final_iteration"] == best
    assert "RBFNN, no Q: predicted to diverge" in (out / "report.md").read_text()


def test_the_c_learner_fmu_stops_where_the_python_one_does(stiff_run):
    """The FMU's q_cutoff and its guard's drift rule: the same iterations and the same stop."""
    m, _ = stiff_run
    py, c = m["methods"]["RBFNN, no Q"], m["methods"]["C, no Q"]
    assert c["status"] == "stopped" and best_and_stop(c) == best_and_stop(py)
    assert np.allclose([it["e_rms"] for it in c["iterations"]], [it["e_rms"] for it in py["iterations"]], rtol=1e-9)


def test_the_p_type_ilc_is_predicted_to_diverge_and_is_stopped_within_3_of_its_best(stiff_run):
    m, _ = stiff_run
    entry = m["methods"]["P-type"]
    assert entry["convergence"]["predicted"] == "diverges"
    best, ran = best_and_stop(entry)
    assert entry["status"] == "stopped" and ran - best <= 3


# ---- the guard on the sequences measured (e_rms in nm, NURBS seed 1000, 2 s, 31 iterations with the guard off):
# the RBFNN on the stiffer stage without and with its filter (1500 Hz), on the nominal stage (filter 1000 Hz: at
# the noise floor), and the P-type ILC on x_r on the nominal stage (its slow divergence from iteration 6)

KI_NO_Q = [131.8426, 55.8731, 57.6358, 54.7944, 55.7037, 62.2376, 62.7291, 62.722, 60.9561, 67.7515, 60.6194,
           64.9348, 75.2481, 73.4202, 80.2208, 80.9479, 82.3717, 85.3585, 88.42, 85.3684, 81.2333, 94.2371, 99.34,
           100.4364, 95.2205, 100.8639, 110.2063, 110.0619, 113.8714, 118.7668, 121.9521]
KI_Q1500 = [131.8426, 58.5962, 57.9738, 55.5495, 52.6308, 53.966, 54.7664, 55.9085, 55.1546, 51.0489, 49.0415,
            53.5887, 51.7733, 54.1589, 53.5775, 57.1389, 53.7335, 53.4279, 56.4497, 55.7227, 54.0202, 53.7552,
            56.4385, 48.7288, 54.7395, 55.7671, 56.711, 54.388, 55.1355, 52.3992, 58.3945]
NOMINAL = [448.7498, 89.8576, 18.1924, 4.2182, 2.2148, 2.0847, 2.0643, 2.0731, 2.0906, 2.054, 2.0745, 2.0541, 2.067,
           2.0519, 2.0579, 2.0657, 2.0587, 2.0735, 2.0462, 2.0965, 2.0813, 2.0816, 2.0714, 2.0645, 2.053, 2.0666,
           2.0714, 2.0619, 2.0747, 2.0651, 2.0755]
P_TYPE_NOMINAL = [448.7498, 95.0542, 20.6262, 5.1384, 2.5505, 2.3466, 2.3948, 2.5898, 2.8937, 3.3557, 4.1584,
                  5.3229, 7.0668, 9.641]


def stop_of(sequence):
    guard = DivergenceGuard()
    for j, e in enumerate(sequence, start=1):
        try:
            guard.check(j, e * 1e-3)
        except LearningStopped as why:
            return j, str(why)
    return None, ""


@pytest.mark.parametrize("sequence, stop, rule", [(KI_NO_Q, 7, "drifted"), (P_TYPE_NOMINAL, 9, "grew for 3"),
                                                  (KI_Q1500, None, ""), (NOMINAL, None, "")])
def test_the_guard_stops_drifts_within_3_iterations_of_the_best_and_not_noise(sequence, stop, rule):
    j, why = stop_of(sequence)
    assert j == stop and rule in why, why
    if stop is not None:
        assert j - (int(np.argmin(sequence[:j])) + 1) <= 3


@pytest.mark.parametrize("name", ["NO-ILC", "Combined"])
def test_the_norm_optimal_ilc_with_its_automatic_q_is_predicted_to_converge_and_does_not_drift(stiff_run, name):
    """Its Q, chosen from the identified loop and the first trial's error below the robust Q (1426 Hz), is
    at twice that error's band (about 215 Hz), far below the 1.83 kHz oscillation; the prediction it is
    recorded with names that Q; the run learns in one trial and stays within the noise-driven spread of
    the RBFNN's level to the end (48.6-57.5 nm measured; before the band ignored what lies above the robust
    Q, Q sat at 1426 Hz, the error rose from 55 to 84 nm and the guard stopped both)."""
    m, out = stiff_run
    entry = m["methods"][name]
    c = entry["convergence"]
    assert c["q_chosen"] == "auto" and 100 < c["q_cutoff_hz"] < 600, c
    assert c["predicted"] == "converges" and c["max_factor"] < 1.0
    assert entry["status"] == "done" and len(entry["iterations"]) == ITERS
    e = [it["e_rms"] for it in entry["iterations"]]
    assert e[1] < e[0] and max(e[1:]) < 1.3 * min(e), e
    rbfnn = [it["e_rms"] for it in m["methods"]["RBFNN"]["iterations"]]
    assert np.mean(e[-5:]) < 1.1 * np.mean(rbfnn[-5:])
    assert f"{name}: predicted to converge" in (out / "report.md").read_text()


def test_an_automatic_q_backs_off_where_a_large_stroke_pumps_the_ring(fmus, tmp_path, monkeypatch):
    """A 0-60 um, 150 Hz sine on the stiffer stage: with Q at the robust 1426 Hz the error above Q grew from
    54 nm to 0.5, 2.4 and 3.8 um over trials 1-4 and the guard stopped the ILC at 5.6 um (the loop at this
    stroke is not the small-signal one identified). Q now halves where that happens (to 713 Hz after trial
    2), and the ILC learns: 6384, 931, 353, 120 nm ... (the RBFNN: 151 nm at trial 10)."""
    from reflearn.master import run_scenario
    monkeypatch.chdir(tmp_path)
    raw = {"run": {"name": "ring", "iterations": 5, "out": str(tmp_path / "run"), "signals": "npz"},
           "plant": {"fmu": "bundled:PiezoStage", "parameters": {"Ki": 3000.0}},
           "trajectory": {"kind": "sine", "wave": {"frequency": 150.0, "amplitude": 30.0, "periods": 20}},
           "method": [{"name": "NO-ILC", "learner": "ilc_norm_optimal"}]}
    out = run_scenario(scenario.parse(raw), quiet=True)
    entry = json.loads((out / "metrics.json").read_text())["methods"]["NO-ILC"]
    e = [it["e_rms"] for it in entry["iterations"]]
    assert entry["status"] == "done" and len(e) == 5, (entry["status"], e)
    assert e[3] < 0.05 * e[0] and e[3] < 0.3, e
    backoffs = entry["convergence"]["q_backoffs"]
    assert backoffs and all(b[1] == b[0] / 2 for b in backoffs) and backoffs[0][0] > 1000, backoffs
    assert entry["convergence"]["q_cutoff_hz"] == backoffs[-1][1]
