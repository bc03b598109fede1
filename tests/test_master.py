"""The master end to end: scenario files, the real FMUs, run folders on disk."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

from reflearn import scenario
from reflearn.master import run_scenario
from reflearn.results import RunFolder
from reflearn.scenario import ScenarioError

REPO = Path(__file__).resolve().parents[1]
SCEN = REPO / "scenarios"


def reflearn(*args, cwd):
    return subprocess.run([sys.executable, "-m", "reflearn.cli", *args], cwd=cwd, capture_output=True, text=True)


def test_baseline_pid_end_to_end(fmus, in_tmp):
    proc = reflearn("run", str(SCEN / "baseline_pid.toml"), "--out", "run1", cwd=in_tmp)
    assert proc.returncode == 0, proc.stderr
    root = in_tmp / "run1"
    m = json.loads((root / "metrics.json").read_text())["methods"]["PID"]["iterations"][0]
    assert 0.3 <= m["e_rms"] <= 0.7 and 1.0 <= m["e_max"] <= 2.0
    sig = read_csv(str(root / "PID" / "iter_001.csv"))
    assert set(sig.dtype.names) == {"time", "x_d", "x_r", "u_ff", "x"}
    assert np.array_equal(sig["x_r"], sig["x_d"])
    resolved = json.loads((root / "scenario.json").read_text())
    assert resolved["run"]["threshold"] == 0.0 and resolved["plant"]["fmi_version"] == 2
    report = (root / "report.md").read_text()
    assert "| PID | 1 |" in report and (root / "plots" / "trajectory.png").stat().st_size > 1000
    assert "PID" in proc.stdout and "report:" in proc.stdout


def _final_x(root, method="PID", j=1):
    return RunFolder(root).read_iteration(method, j)["x"]


def test_vendor_fmu_driven_by_the_map_alone(fmus, in_tmp):
    ours = run_scenario(scenario.load(SCEN / "baseline_pid.toml", ['run.out="a"', "trajectory.duration=0.5"]), quiet=True)
    theirs = run_scenario(scenario.load(SCEN / "vendor_swap.toml", ['run.out="b"', "trajectory.duration=0.5"]), quiet=True)
    assert np.allclose(_final_x(ours), _final_x(theirs), rtol=0, atol=1e-9)


def test_fmi2_and_fmi3_plants_give_the_same_run(fmus, in_tmp):
    a = run_scenario(scenario.load(SCEN / "baseline_pid.toml", ['run.out="a"', "trajectory.duration=0.5"]), quiet=True)
    b = run_scenario(scenario.load(SCEN / "baseline_pid.toml", ['run.out="b"', "trajectory.duration=0.5",
                                                                "plant.fmi_version=3"]), quiet=True)
    assert np.array_equal(_final_x(a), _final_x(b))


BAD = [
    ("[run]\nname='x'\nbogus=1\n", "run.bogus", "unknown key"),
    ("[run]\niterations=2\n", "run.name", "missing"),
    ("[run]\nname='x'\niterations='many'\n", "run.iterations", "expected an integer"),
    ("[run]\nname='x'\n[trajectory]\nkind='spline'\n", "trajectory.kind", "expected one of"),
    ("[run]\nname='x'\n[plant.map]\nx_r='setpoint'\n", "plant", "no variable 'setpoint'"),
    ("[run]\nname='x'\n[plant.map]\nx='u'\n", "plant", "cannot be converted to um"),
    ("[run]\nname='x'\n[plant.map]\nx_r='Kp'\n", "plant", "causality 'parameter', expected input"),
    ("[run]\nname='x'\n[plant.parameters]\nnoise='high'\n", "plant.parameters.noise", "expected a number"),
    ("[run]\nname='x'\n[[method]]\nname='A'\nlearner='magic'\n", "method[0].learner", "expected one of"),
    ("[run]\nname='x'\n[[method]]\nname='A'\nlearner_options={alfa=1}\nlearner='rbfnn'\n", "method.learner_options",
     "alfa"),
    ("[run]\nname='x'\n[[method]]\nname='A'\nlearner_options={alpha=1e308}\nlearner='rbfnn'\n",
     "method.learner_options", "alpha^2 K |S|^2 = inf is out of range"),           # was an OverflowError
    ("[run]\nname='x'\n[[method]]\nname='A'\nlearner_options={cutoff=nan}\nlearner='rbfnn'\n",
     "method.learner_options.cutoff", "nan is not a finite number"),
    ("[run]\nname='x'\n[[method]]\nname='A'\nlearner_options={lead=2.5}\nlearner='ilc_reference'\n",
     "method.learner_options", "lead = 2.5: a whole number of samples"),
    ("[run]\nname='x'\n[[method]]\nname='A'\nlearner='fmu'\nlearner_fmu='bundled:ReferenceLearner'\n"
     "learner_options={method=7}\n", "method.learner_fmu",
     "learner_options.method = 7 is outside its declared range [0.0, 2.0]"),       # a RuntimeError before
    ("[run]\nname='x'\n[[method]]\nname='A'\nlearner='fmu'\nlearner_fmu='bad.toml'\n", "method.learner_fmu",
     "not a readable zip archive"),                                                # read unchecked before
    ("[run]\nname='x'\n[plant.parameters]\nnot_a_param=1.0\n", "plant", "no variable 'not_a_param'"),
    ("[run\nname='x'\n", "(syntax)", "not valid TOML"),
]


@pytest.mark.parametrize("text,key,message", BAD)
def test_bad_scenarios_name_the_key(fmus, in_tmp, text, key, message):
    path = in_tmp / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as err:
        run_scenario(scenario.load(path, ["trajectory.duration=0.3"]), file=path, quiet=True)
    assert err.value.key == key
    assert message in str(err.value) and "bad.toml" in str(err.value)


def test_a_lead_longer_than_the_task_fails_its_method_in_one_line(fmus, in_tmp):
    """An ILC lead of more samples than the task has (a traceback from numpy before): the method fails, nothing
    ran, the others run, exit 1."""
    proc = reflearn("run", str(SCEN / "baseline_pid.toml"), "--out", "o", "--set", "trajectory.duration=0.3",
                    "--set", "method.learner=ilc_reference", "--set", "method.learner_options={lead=100000}",
                    cwd=in_tmp)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    entry = json.loads((in_tmp / "o" / "metrics.json").read_text())["methods"]["PID"]
    assert entry["status"] == "failed" and "lead = 100000 samples is not shorter than the task (3000 samples)" \
        in entry["message"]
    assert (in_tmp / "o" / "report.md").exists()


def test_cli_reports_a_bad_scenario_in_one_line(in_tmp):
    (in_tmp / "bad.toml").write_text("[run]\nname='x'\nbogus=1\n")
    proc = reflearn("run", "bad.toml", cwd=in_tmp)
    assert proc.returncode == 1
    assert proc.stderr.strip().count("\n") == 0 and "run.bogus: unknown key" in proc.stderr


def test_killed_run_keeps_finished_iterations(fmus, in_tmp):
    proc = subprocess.Popen([sys.executable, "-m", "reflearn.cli", "run", str(SCEN / "baseline_pid.toml"),
                             "--out", "killed", "--quiet", "--set", "run.iterations=30",
                             "--set", "method.learner=rbfnn", "--set", "method.learner_options={patience=1000}"],
                            cwd=in_tmp,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    metrics = in_tmp / "killed" / "metrics.json"
    deadline = time.time() + 120
    done = 0
    while time.time() < deadline and proc.poll() is None:
        if metrics.exists():
            done = len(json.loads(metrics.read_text())["methods"].get("PID", {}).get("iterations", []))
            if done >= 2:
                break
        time.sleep(0.01)
    assert proc.poll() is None, proc.stderr.read()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    data = json.loads(metrics.read_text())
    its = data["methods"]["PID"]["iterations"]
    assert len(its) >= 2
    for j in range(1, len(its) + 1):
        sig = read_csv(str(in_tmp / "killed" / "PID" / f"iter_{j:03d}.csv"))
        assert len(sig) == 20000
    # a write cut by SIGKILL can only leave a hidden temporary beside the file it replaces
    assert all(p.name.startswith(".") for p in (in_tmp / "killed").rglob("*.tmp"))


@pytest.mark.parametrize("path", sorted(p for p in SCEN.glob("*.toml") if "\n[trial]" not in p.read_text()),
                         ids=lambda p: p.stem)     # the [trial] scenarios drive recordings: tests/test_trial.py
def test_every_shipped_scenario_runs(fmus, in_tmp, path):
    """Every scenario under scenarios/, shortened: 2 iterations of a 0.5 s trajectory."""
    over = ['run.out="short"', "run.iterations=2", "trajectory.duration=0.5", "dnn.epochs=5",
            "dnn.train_duration=1.0", "dnn.train_seeds=[1, 2]"]
    root = run_scenario(scenario.load(path, over), file=path, quiet=True)
    metrics = json.loads((root / "metrics.json").read_text())
    for name, m in metrics["methods"].items():
        assert m["iterations"], name
        assert all(np.isfinite(it["e_rms"]) for it in m["iterations"])
    assert (root / "report.md").exists()
    # the result objects read metrics.json and write back the same table, key order included
    read = RunFolder(root).read_metrics()
    assert json.dumps(read.to_json()) == json.dumps(metrics)
    assert all(m.kept() is m.iterations[m.kept_iteration() - 1] for m in read.methods.values())


@pytest.mark.parametrize("assignment,words", [("method=3", "expected SECTION.KEY=VALUE"),
                                              ("run.iterations.x=3", "iterations is a value, not a table"),
                                              ("trajectory.duration=0.1", "needs at least 0.3 s"),
                                              ("trajectory.low=70.0", "must be below trajectory.high")])
def test_bad_overrides_name_the_key(in_tmp, assignment, words):
    with pytest.raises(ScenarioError, match=words):
        scenario.load(SCEN / "baseline_pid.toml", [assignment])


def test_a_parameter_outside_its_range_and_a_file_that_is_not_an_fmu_are_one_line_errors(fmus, in_tmp):
    (in_tmp / "fake.fmu").write_text("not a zip")
    for sets, words in ((["plant.parameters.m=0.0"], "outside its declared range"),
                        ([f'plant.fmu="{in_tmp / "fake.fmu"}"'], "not a readable zip archive")):
        args = ["run", str(SCEN / "baseline_pid.toml"), "--quiet"] + [a for s in sets for a in ("--set", s)]
        proc = reflearn(*args, cwd=in_tmp)
        assert proc.returncode == 1 and words in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


def test_run_exits_1_when_a_method_failed(in_tmp):
    from reflearn.fmi.build import build_folder
    fmu = build_folder(Path(__file__).parent / "broken_fmus" / "NanStage", in_tmp, (2,))[0]
    proc = reflearn("run", str(SCEN / "baseline_pid.toml"), "--quiet", "--set", f'plant.fmu="{fmu}"',
                    "--set", "trajectory.duration=0.3", cwd=in_tmp)
    assert proc.returncode == 1 and "NaN or Inf" in proc.stderr and "Traceback" not in proc.stderr


def test_the_key_table_in_scenarios_readme_is_the_schema():
    from reflearn.scenario import key_table
    text = (REPO / "scenarios" / "README.md").read_text()
    start = text.index("-->\n", text.index("<!-- keys:")) + 4
    assert text[start:text.index("\n<!-- end of keys -->")] == key_table()
    assert "`method[].learner_fmu`" in key_table() and "`trial.sample_time`" in key_table()


# sha256 of each bundled scenario as resolved (its to_dict, scenario.json's table, with this checkout's path as "<repo>" where
# a resolved path holds it; the typing left them as the dicts had them, issue 20's [dnn] defaults changed
# them once more, issue 27's [dnn] family, band, stroke and speed once more and its from_runs once more, run.reset, return_time, cycles and settle_cycles once more, trial.cycles and settle_cycles once more, the identities below not; a single-axis scenario's table has no trajectory.scan, so issue 18's scans left them): run folders,
# checkpoints, sweeps and cached models compare these digests, so the objects must serialise exactly as the
# dicts did
BUNDLED_DIGESTS = {
    "baseline_pid.toml": "8b957c1487c0e917f3a4fa3b47c0cd9d06ea3d284d134870204ed9b6098e59fd",
    "baselines_table3.toml": "0f17dc043a5e594a651cc01ca02e8a6bbde7d9377a9e9b28dc2aa5b692d04ee2",
    "baselines_table4.toml": "a750dd6695d665b9fdf4e96d7b54f984e452c5611d20f2ddfc16c85abc987f91",
    "hybrid.toml": "5615c90b3107b2b91ee17f51e8fe4aa88c8dc9350d50632e1ab2bb6d4273ec8b",
    "hybrid_vs_ilc_table4.toml": "2c1e769700cd8da173b75fc285aaee723b6a6b9e0afc1be8d0ba6b3d01b4ed09",
    "identify.toml": "92f3d5c66139122229f1723289b9006d292fe6690d1c40cf9d48c1915f6c3ffb",
    "offline_table3.toml": "b840fafc75152cbdfdf0cebd0b94933581b916a6ded768502bafd936e0a654b0",
    "online.toml": "165f10aa901d3888ad1096de3d17ae65a916c859c764d95c4ea84bc216e132ca",
    "raster_xy.toml": "ea7c5c500265f598c6cabbd5d4fdbc7a0b452eb57a55497e46e37dd6ee0f6cc2",
    "raster_xy_strong_coupling.toml": "d6f3afe103f1bd6cc55b0d4f1324ca7b6ac18c99360668004130a1ac52a2e55c",
    "robustness_sweep.toml": "6fd29e3355888bd96a8ac85ff5121d88517dfc1b1e694f0f8916368e47a3d05b",
    "sine_100hz.toml": "0f3f68e9933b7319c3cb2d5de11fa99b0f1aded88e6b5f57d2aa158de9f25cfe",
    "trial_hybrid.toml": "2a7752d203875f88f3cb1598ac3c7def12a4dee87e78cd2ef1053aa03e4ab5d8",
    "trial_raster_xy.toml": "9597fef3e6f2b12e00b23ed0e2b92bf8960a3f7cf4699d0e17ce2e4a2730cd04",
    "vendor_swap.toml": "7584001b2a78e8926298c0ee744d24260d899fdf046d2c2d3a6130e7b5a4d5de",
}


# sha256 of each bundled scenario's identity_dict (what Scenario.digest hashes: the keys that differ from
# their defaults, digest scheme 2), "<repo>" for this checkout's path as above. A key added with a default
# leaves these as they are (tests/test_upgrade.py); they change only when a bundled scenario does.
BUNDLED_IDENTITIES = {
    "baseline_pid.toml": "afd8fee3a57c65b57d08ae0e862c145268c8eb64c5c69d7218336ab94846d7d6",
    "baselines_table3.toml": "6f651c4608d98239b0481d82269351ea375d6d953053588aa2e621b4b4d40f56",
    "baselines_table4.toml": "5e8c2bf4058bd88e10a88127ae63790bdb03a422e49ecd39b717281415e1c043",
    "hybrid.toml": "e790cb6f96ec0801e910ed6e1579cf84f1f6011a45a6f06feef81a2c8252cfd6",
    "hybrid_vs_ilc_table4.toml": "fcedd02c23a228ff128951402ae9363bd17f92a4357810bf9d7d370a7f9aec06",
    "identify.toml": "762dd86ed0c36aa884f8c7d01a2f60439b8cb0e30d26d63b5e15d2e7e321822f",
    "offline_table3.toml": "20fba3837214513b0c773c7cc37c99bd565ac6c723582ad7bcfc184d8ef73997",
    "online.toml": "7d8354f842ea6a57f6df11edb051a4c18f62770e8a8b9999f29b95a0d79c884e",
    "raster_xy.toml": "c372d237a76005da8aeafaaa6e9a0ec95e08978d08e433ecf745d693b4c3dc82",
    "raster_xy_strong_coupling.toml": "1f8a7cacbf36011f49a9026e5b6f8bc5d40c964e2349045392ff4d0412ca2e8f",
    "robustness_sweep.toml": "d958dec4bb40d21150451798d645f2a1072266216496f39961544dfbd6072eb1",
    "sine_100hz.toml": "1d104953dbc879352f181e8fde20e78e3378b99f745f6dd610a380682cc34439",
    "trial_hybrid.toml": "1787576104956755b92b3025b155e4f6f96d59dc39539683e0a06838234ee01e",
    "trial_raster_xy.toml": "d5bf86f9539e24145aad920ba17aae8c9f1f224709b9bfeb83512e51c87818f4",
    "vendor_swap.toml": "07d29323ad8d63359d498f488483d8057319e4eac910e523458690dc23be1b4c",
}


@pytest.mark.parametrize("name", sorted(BUNDLED_DIGESTS))
def test_a_resolved_scenario_serialises_as_it_did(name):
    """The typed scenario's to_dict is the dict scenario.json held, and reads back to the same object."""
    import dataclasses
    import hashlib
    resolved = scenario.load(SCEN / name)
    data = resolved.to_dict()
    text = json.dumps(data, sort_keys=True)
    assert hashlib.sha256(text.replace(str(REPO), "<repo>").encode()).hexdigest() == BUNDLED_DIGESTS[name]
    ident = json.dumps(resolved.identity_dict(), sort_keys=True)
    assert hashlib.sha256(ident.replace(str(REPO), "<repo>").encode()).hexdigest() == BUNDLED_IDENTITIES[name]
    if str(REPO) not in ident:
        assert resolved.digest() == BUNDLED_IDENTITIES[name]
    back = scenario.Scenario.from_dict(json.loads(json.dumps(data)))
    assert back == resolved and back.to_dict() == data and back.digest() == resolved.digest()
    with pytest.raises(dataclasses.FrozenInstanceError):
        resolved.run.iterations = 2


def test_report_plots_thin_long_signals_but_keep_every_peak():
    from reflearn.report import _envelope
    for n, spike in ((600_000, 123_457), (600_001, 600_000), (40_001, 40_000)):    # the last block short
        t = np.arange(n) * 1e-4
        y = np.sin(2 * np.pi * 3 * t)
        y[spike] = 5.0                     # one spike the plot must still show, the last sample too
        tt, yy = _envelope(t, y, 20_000)
        assert len(yy) <= 20_002 and len(tt) == len(yy) and np.all(np.diff(tt) >= 0)
        assert yy.max() == 5.0 and yy.min() == y.min()
    short = np.arange(100.0)
    assert _envelope(short, short)[1] is short


def test_background_writes_keep_their_order_skip_after_a_failure_and_raise_it_once():
    from reflearn.results import BackgroundWrites
    writes, seen = BackgroundWrites(), []

    def fail():
        raise OSError(28, "No space left on device")
    writes.submit(time.sleep, 0.5)      # the thread is busy while the others queue up behind it
    for job in (lambda: seen.append(1), lambda: seen.append(2), fail, lambda: seen.append(4)):
        writes.submit(job)
    with pytest.raises(OSError, match="No space left"):
        writes.wait()
    writes.wait()           # raised once: the method that handled it can still finish
    writes.close()
    assert seen == [1, 2]   # in order, and nothing after the failure
