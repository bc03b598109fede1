"""Runs of two axes (issue 18): a raster scan on the real bundled XYStage FMU through `reflearn run`,
with its per-axis files, metrics (each axis and the contour error), report, learners (Python and the
C learner FMU, one per axis) and a DNN per axis; and the scenario checks that keep single-axis parts
out of a scan."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from reflearn import scenario
from reflearn.metrics import tracking_metrics
from reflearn.results import read_signals
from reflearn.scenario import ScenarioError

SCAN = """
[run]
name = "scan"
iterations = {iters}
[plant]
fmu = "bundled:XYStage"
[trajectory]
kind = "raster"
scan = {{lines = 4}}
"""


def _write(tmp: Path, text: str) -> Path:
    path = tmp / "scan.toml"
    path.write_text(text)
    return path


def _run(path: Path, *args, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "reflearn.cli", "run", str(path), "--quiet", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


@pytest.mark.parametrize("extra, key, words", [
    ('[trajectory]\nkind = "raster"\nscan = {linez = 4}\n', "trajectory.scan.linez", "unknown parameter"),
    ('[trajectory]\nkind = "nurbs"\nscan = {lines = 4}\n', "trajectory.scan", "only for a scan"),
    ('[trajectory]\nkind = "raster"\n[[method]]\nname = "F"\ngenerator = "forward_dnn"\n', "method[0].generator",
     "single-axis"),
    ('[[method]]\nname = "C"\nlearner = "ilc_cross"\n', "method[0].learner", "across the axes"),
    ('[plant.map]\nz_r = "x_r"\n', "plant.map.z_r", "unknown signal"),
])
def test_a_scan_scenario_refuses_what_does_not_fit_it(tmp_path, extra, key, words):
    path = _write(tmp_path, '[run]\nname = "s"\n' + extra)
    with pytest.raises(ScenarioError) as e:
        scenario.load(path)
    assert e.value.key == key and words in str(e.value), str(e.value)


def test_a_scan_has_two_axes_and_each_run_its_own_signal_names(tmp_path):
    resolved = scenario.load(_write(tmp_path, SCAN.format(iters=1) + '[plant.map]\ny_r = "y_r"\n'))
    assert resolved.axes.names == ("x", "y") and resolved.plant.map["y_r"].name == "y_r"
    assert scenario.load(_write(tmp_path, '[run]\nname = "s"\n')).axes.names == ("x",)
    with pytest.raises(ScenarioError) as e:         # one axis: the single-axis names only, as before
        scenario.load(_write(tmp_path, '[run]\nname = "s"\n[plant.map]\ny_r = "y_r"\n'))
    assert str(e.value).endswith("plant.map.y_r: unknown signal (expected x_r, x, u_ff, d, x_true or u)")
    with pytest.raises(ScenarioError) as e:         # a scan: per-axis names, not the single-axis u_ff
        scenario.load(_write(tmp_path, SCAN.format(iters=1) + '[plant.map]\nu_ff = "u_ff_x"\n'))
    assert e.value.key == "plant.map.u_ff" and "u_ff_y" in str(e.value)
    for scan, key, words in (("limits = {stroke_z = [0.0, 1.0]}", "trajectory.scan.limits", "stroke_x"),
                             ("limits = {stroke_x = [0.0]}", "trajectory.scan.limits.stroke_x", "two finite numbers"),
                             ("limits = {stroke_x = [5.0, 1.0]}", "trajectory.scan.limits.stroke_x", "low < high"),
                             ("limits = {max_speed = -1.0}", "trajectory.scan.limits.max_speed", "> 0"),
                             ("rest_position = [1.0]", "trajectory.scan.rest_position", "two finite numbers")):
        with pytest.raises(ScenarioError) as e:
            scenario.load(_write(tmp_path, SCAN.format(iters=1).replace("{lines = 4}", f"{{lines = 4, {scan}}}")))
        assert e.value.key == key and words in str(e.value), str(e.value)


SWAPPED = """[plant.map]
x_r = "y_r"
y_r = "x_r"
x = "y"
y = "x"
x_true = "y_true"
y_true = "x_true"
"""


def test_the_plant_map_connects_each_axis_to_the_variables_it_names(fmus, tmp_path):
    """Our x mapped onto the FMU's y axis and back, on a stage whose y servo is off (controller_y = 3: the
    axis does not follow its reference): the axis that fails is the one mapped onto the FMU's y. A stroke
    limit the scan breaks is refused before anything runs."""
    pid = SCAN.format(iters=1).replace("[trajectory]", "[plant.parameters]\ncontroller_y = 3\n[trajectory]") + \
        '[[method]]\nname = "PID"\n'
    errors = {}
    for name, text in (("plain", pid), ("swapped", pid.replace("[trajectory]", SWAPPED + "[trajectory]"))):
        r = _run(_write(tmp_path, text), "--out", name, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        it = json.loads((tmp_path / name / "metrics.json").read_text())["methods"]["PID"]["iterations"][0]
        errors[name] = {a: it["axes"][a]["e_rms"] for a in "xy"}
    assert errors["plain"]["y"] > 10 * errors["plain"]["x"], errors
    assert errors["swapped"]["x"] > 10 * errors["swapped"]["y"], errors
    narrow = pid.replace("{lines = 4}", "{lines = 4, limits = {stroke_x = [-10.0, 50.0]}}")
    r = _run(_write(tmp_path, narrow), "--out", "narrow", cwd=tmp_path)
    assert r.returncode == 1 and "outside the stage's stroke_x = (-10.0, 50.0) um" in r.stderr, r.stderr


def test_a_bad_scan_parameter_is_named_when_the_scan_is_made(fmus, tmp_path):
    r = _run(_write(tmp_path, SCAN.format(iters=1).replace("{lines = 4}", "{lines = 4, line_rate = 400.0}")),
             cwd=tmp_path)
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert "trajectory.scan: raster: bandwidth = 50 Hz is below line_rate = 400 Hz" in r.stderr, r.stderr


@pytest.fixture(scope="module")
def raster_run(fmus, tmp_path_factory):
    """PID, RBFNN per axis and the C learner FMU per axis on a 4-line raster, 3 iterations."""
    root = tmp_path_factory.mktemp("scan")
    text = SCAN.format(iters=3) + """
[[method]]
name = "PID"
iterations = 1
[[method]]
name = "RBFNN"
learner = "rbfnn"
[[method]]
name = "RBFNN FMU"
learner = "fmu"
learner_options = { state_file = "learned.state" }
"""
    r = _run(_write(root, text), "--out", "out", cwd=root)
    assert r.returncode == 0, r.stderr
    return root / "out", r.stdout


def test_iteration_files_have_a_column_per_axis_and_metrics_per_axis_and_contour(raster_run):
    out, _ = raster_run
    m = json.loads((out / "metrics.json").read_text())
    assert m["noise_floor_rms"] == pytest.approx(np.hypot(0.002, 0.002))      # noise_rms_x, noise_rms_y
    for name, j in (("PID", 1), ("RBFNN", 3)):
        sig = read_signals(out / name.replace(" ", "_") / f"iter_{j:03d}.csv")
        assert list(sig) == ["time", "x_d", "x_r", "u_ff_x", "x", "y_d", "y_r", "u_ff_y", "y"]
        it = m["methods"][name]["iterations"][j - 1]
        dist = np.hypot(sig["x"] - sig["x_d"], sig["y"] - sig["y_d"])
        assert it["e_rms"] == pytest.approx(np.sqrt(np.mean(dist ** 2)), rel=1e-9)
        assert it["e_max"] == pytest.approx(np.max(dist), rel=1e-9)
        for a in "xy":
            want = tracking_metrics(sig[a], sig[f"{a}_d"])
            assert it["axes"][a]["e_rms"] == pytest.approx(want["e_rms"], rel=1e-9)
            assert "e_rms_true" in it["axes"][a]
        assert it["e_rms"] >= max(it["axes"][a]["e_rms"] for a in "xy")
    ref = read_signals(out / "RBFNN" / "final_reference.csv")
    assert list(ref) == ["time", "x_r", "u_ff_x", "y_r", "u_ff_y"]


def test_per_axis_learning_lowers_both_axes_and_the_c_learner_fmu_matches_python(raster_run):
    out, stdout = raster_run
    m = json.loads((out / "metrics.json").read_text())["methods"]
    its = m["RBFNN"]["iterations"]
    for a in "xy":
        assert its[2]["axes"][a]["e_rms"] < 0.2 * its[0]["axes"][a]["e_rms"], a
    assert its[2]["e_rms"] < 0.1 * m["PID"]["iterations"][0]["e_rms"]
    for a, b in zip(its, m["RBFNN FMU"]["iterations"]):
        assert b["e_rms"] == pytest.approx(a["e_rms"], rel=1e-6)
    assert "contour e_rms [um]" in stdout and "e_rms y" in stdout


def test_a_scans_reference_is_exported_per_axis_under_that_axiss_names(raster_run, tmp_path):
    out, _ = raster_run
    r = subprocess.run([sys.executable, "-m", "reflearn.cli", "export", str(out), "--reference", "csv", "--method",
                        "RBFNN", "--axis", "y", "--out", str(tmp_path / "y.csv")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    got, kept = read_signals(tmp_path / "y.csv"), read_signals(out / "RBFNN" / "final_reference.csv")
    assert list(got) == ["time", "y_r", "u_ff_y", "y_d"]
    assert np.allclose(got["y_r"], kept["y_r"], rtol=0, atol=1e-9) and not np.allclose(got["y_r"], kept["x_r"])
    assert json.loads((tmp_path / "y.csv.json").read_text())["units"] == {"time": "s", "y_r": "um", "u_ff_y": "V",
                                                                           "y_d": "um"}


def test_a_learner_fmus_state_file_is_one_per_axis(raster_run, tmp_path):
    """Two learners writing one state file would refuse each other's state: each axis's FMU has its own,
    in the run (the learners the master makes) and in the exported FMUs."""
    import zipfile
    from reflearn.wiring import make_learner
    out, _ = raster_run
    resolved = scenario.Scenario.from_dict(json.loads((out / "scenario.json").read_text()))
    learner = make_learner(resolved.method("RBFNN FMU"), 1e-4, "s.toml", resolved.axes)
    assert [lrn.params["state_file"] for lrn in learner.learners] == ["learned_x.state", "learned_y.state"]
    for a in "xy":
        r = subprocess.run([sys.executable, "-m", "reflearn.cli", "export", str(out), "--learner", "--method",
                            "RBFNN FMU", "--axis", a, "--out", str(tmp_path / f"{a}.fmu")], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        with zipfile.ZipFile(tmp_path / f"{a}.fmu") as z:
            assert f'start="learned_{a}.state"' in z.read("modelDescription.xml").decode()


def test_validate_checks_each_axis_of_a_scan(fmus, tmp_path):
    path = _write(tmp_path, SCAN.format(iters=1) + '[plant.map]\ny = "no_such_y"\n')
    from reflearn.fmi import build as fmubuild
    r = subprocess.run([sys.executable, "-m", "reflearn.cli", "validate", str(fmubuild.bundled_fmu("XYStage", 2)),
                        "--scenario", str(path)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 1, r.stdout + r.stderr
    x_part, y_part = r.stdout.split("== axis y")
    assert "== axis x" in x_part and "Verdict: can be driven" in x_part
    assert "no variable 'no_such_y'" in y_part and "cannot be driven" in y_part
    assert "fix: map it with --map y=NAME" in y_part and "--map x=" not in y_part       # in axis y's names
    js = subprocess.run([sys.executable, "-m", "reflearn.cli", "validate", str(fmubuild.bundled_fmu("XYStage", 2)),
                         "--scenario", str(path), "--json"], capture_output=True, text=True, timeout=600)
    data = json.loads(js.stdout)
    assert data["driveable"] is False and data["axes"]["x"]["driveable"] and not data["axes"]["y"]["driveable"]


def test_the_report_has_the_xy_path_and_per_axis_columns(raster_run):
    out, _ = raster_run
    text = (out / "report.md").read_text()
    assert "plots/path_xy.png" in text and "plots/error.png" in text
    assert "| e_max x | e_rms x | e_max y | e_rms y |" in text
    assert (out / "plots" / "path_xy.png").stat().st_size > 10_000


def test_a_dnn_per_axis_is_trained_once_from_2d_runs_and_beats_the_servos(fmus, tmp_path):
    text = SCAN.format(iters=1) + """
[dnn]
train_seeds = [1, 2, 3]
train_duration = 2.0
epochs = 8
[[method]]
name = "PID"
[[method]]
name = "Offline-DNN"
generator = "dnn"
model = "m"
"""
    r = _run(_write(tmp_path, text), "--out", "out", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    metas = {a: json.loads((tmp_path / "m" / a / "model.json").read_text()) for a in "xy"}
    assert metas["x"]["axis"] == "x" and metas["y"]["key"]["axis"] == "y"
    assert metas["x"]["training_data_sha256"] != metas["y"]["training_data_sha256"]
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())["methods"]
    assert m["Offline-DNN"]["model"] == str((tmp_path / "m").resolve())
    pid, dnn = m["PID"]["iterations"][0], m["Offline-DNN"]["iterations"][0]
    assert dnn["e_rms"] < 0.6 * pid["e_rms"]
    assert dnn["axes"]["x"]["e_rms"] < 0.6 * pid["axes"]["x"]["e_rms"]
    stamps = [(tmp_path / "m" / a / "network.npz").stat().st_mtime_ns for a in "xy"]
    again = _run(_write(tmp_path, text), "--out", "again", cwd=tmp_path)      # found, not trained again
    assert again.returncode == 0, again.stderr
    assert [(tmp_path / "m" / a / "network.npz").stat().st_mtime_ns for a in "xy"] == stamps
    train = subprocess.run([sys.executable, "-m", "reflearn.cli", "train", str(tmp_path / "scan.toml")], cwd=tmp_path,
                           capture_output=True, text=True, timeout=600)     # found; a generator FMU per axis
    assert train.returncode == 0, train.stderr
    assert train.stdout.split() == [str(tmp_path / "m")] + [str(tmp_path / "m" / a / "generator.fmu") for a in "xy"]


def test_model_based_ilc_per_axis_and_across_axes_identify_the_coupled_loop_first(fmus, tmp_path):
    """Both read one identified coupled model, identified on the plant when missing: the per-axis ILC
    each axis's own channel, the cross-axis ILC all four; both converge on the scan."""
    text = SCAN.format(iters=4) + """
[identify]
duration = 1.0
[[method]]
name = "ILC per axis"
learner = "ilc_norm_optimal"
learner_options = { model = "coupled" }
[[method]]
name = "Cross-axis ILC"
learner = "ilc_cross"
learner_options = { model = "coupled" }
"""
    r = _run(_write(tmp_path, text), "--out", "out", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    coupled = json.loads((tmp_path / "coupled" / "coupled.json").read_text())
    assert coupled["axes"] == ["x", "y"]
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())["methods"]
    for name in ("ILC per axis", "Cross-axis ILC"):
        its = m[name]["iterations"]
        assert its[3]["e_rms"] < 0.02 * its[0]["e_rms"], name
        assert m[name]["status"] == "done"
    assert m["Cross-axis ILC"]["convergence"]["margin"] > 0
    assert set(m["ILC per axis"]["convergence"]["axes"]) == {"x", "y"}


def _slave(path, name, integers=None):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(str(path))
    vrs = {v.name: v.valueReference for v in md.modelVariables}
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=name)
    slave.instantiate()
    for k, v in (integers or {}).items():
        slave.setInteger([vrs[k]], [v])
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    return slave, vrs


def test_one_exported_learner_fmu_per_axis_learns_the_scan_in_the_hosts_loop(raster_run, tmp_path):
    """`reflearn export RUN --learner --axis x|y`: two C learner FMUs (no reflearn code in the loop) and
    the XYStage FMU stepped together by fmpy as a host would; repetition 1 is the master's iteration 1,
    and each axis's learner lowers its own axis's error over the repetitions. The raster ends at the
    top line and starts at the bottom one: between repetitions the host loop gives the stage a `gap`
    (0.1 s) to go back, where the master resets it instead."""
    from reflearn.fmi import build as fmubuild
    out, _ = raster_run
    paths = {}
    for a in "xy":
        r = subprocess.run([sys.executable, "-m", "reflearn.cli", "export", str(out), "--learner", "--method", "RBFNN",
                            "--axis", a, "--out", str(tmp_path / f"learner_{a}.fmu")], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        paths[a] = tmp_path / f"learner_{a}.fmu"
    refused = subprocess.run([sys.executable, "-m", "reflearn.cli", "export", str(out), "--learner", "--method",
                              "RBFNN"], capture_output=True, text=True)
    assert refused.returncode == 1 and "--axis x or --axis y" in refused.stderr, refused.stderr
    gap = 1000
    plant, pv = _slave(fmubuild.bundled_fmu("XYStage", 2), "plant")
    learners = {a: _slave(paths[a], f"learner_{a}", {"gap": gap}) for a in "xy"}
    sig = read_signals(out / "RBFNN" / "iter_001.csv")
    n, reps, ts = len(sig["time"]), 3, float(sig["time"][1] - sig["time"][0])
    pos = {a: np.empty((n + gap) * reps) for a in "xy"}
    for k in range((n + gap) * reps - gap):
        measured = dict(zip("xy", plant.getReal([pv["x"], pv["y"]])))
        for a, (lrn, lv) in learners.items():
            pos[a][k] = measured[a]
            lrn.setReal([lv["x"]], [measured[a]])
            plant.setReal([pv[f"{a}_r"]], lrn.getReal([lv["x_r"]]))
        for s in [plant] + [lrn for lrn, _ in learners.values()]:
            s.doStep(currentCommunicationPoint=k * ts, communicationStepSize=ts)
    e = {a: [tracking_metrics(pos[a][j * (n + gap):j * (n + gap) + n], sig[f"{a}_d"])["e_rms"] for j in range(reps)]
         for a in "xy"}
    master = json.loads((out / "metrics.json").read_text())["methods"]["RBFNN"]["iterations"]
    for a, (lrn, lv) in learners.items():
        assert e[a][0] == pytest.approx(master[0]["axes"][a]["e_rms"], rel=1e-3), a
        assert e[a][2] < 0.3 * e[a][0], (a, e[a])
        assert lrn.getInteger([lv["repetition"]])[0] == reps
    for s in [plant] + [lrn for lrn, _ in learners.values()]:
        s.terminate()
        s.freeInstance()


@pytest.mark.parametrize("kind", ["lissajous", "spiral"])
def test_a_scan_that_starts_away_from_the_stage_moves_there_first(kind):
    """A run's scan starts at rest where the stage rests (0, 0): the Lissajous (on its centre line) and the
    spiral (at its centre) get a smooth approach, within a quarter of the limits; the raster starts there."""
    from reflearn import scans
    t, xy = scans.scan(kind, sample_time=1e-4)
    _, pattern = getattr(scans, kind)()
    assert np.array_equal(xy[0], [0.0, 0.0]) and np.max(np.abs(pattern[0])) > 10
    assert np.array_equal(xy[-len(pattern):], pattern)           # the pattern itself, after the approach
    move = xy[:len(xy) - len(pattern) + 1]
    speed = np.max(np.abs(np.diff(move, axis=0))) / 1e-4
    assert 0 < speed <= scans.APPROACH_SHARE * scans.ScanLimits().max_speed * 1.001
    assert np.max(np.abs(np.diff(move, 2, axis=0))) / 1e-8 <= scans.APPROACH_SHARE * scans.ScanLimits().max_accel * 1.01
    t0, raster = scans.scan("raster", sample_time=1e-4)
    assert np.array_equal(raster, scans.raster()[1])
    _, away = scans.scan("raster", x_range=(10.0, 60.0))             # a raster away from the rest position too
    assert np.array_equal(away[0], [0.0, 0.0]) and len(away) > len(scans.raster(scans.RasterSpec(x_range=(10.0, 60.0)))[1])
    narrow = scans.ScanLimits(stroke_x=(5.0, 110.0))
    with pytest.raises(ValueError, match="rest position x = 0 um, where the scan starts, is outside stroke_x"):
        scans.scan(kind, narrow, x_range=(10.0, 60.0)) if kind == "lissajous" else scans.scan(
            kind, narrow, center=(40.0, 40.0))
    start = scans.scan(kind, narrow, (5.0, 0.0), **({"x_range": (10.0, 60.0)} if kind == "lissajous" else
                                                     {"center": (40.0, 40.0)}))[1][0]
    assert np.array_equal(start, [5.0, 0.0])


def test_a_resume_of_a_run_whose_trajectory_samples_changed_is_refused(tmp_path):
    """The same scenario can make other samples in another version (a scan's approach): the run's identity
    holds their sha256; a run folder written before it existed is still resumed."""
    from reflearn import checkpoint
    from reflearn.results import RunFolder
    resolved = scenario.load(_write(tmp_path, SCAN.format(iters=1)))
    folder = RunFolder(tmp_path / "run")
    checkpoint.write_identity(folder, checkpoint.run_identity(resolved, {}, np.zeros((5, 2))))
    checkpoint.check_identity(folder, checkpoint.run_identity(resolved, {}, np.zeros((5, 2))), "s.toml")
    with pytest.raises(ScenarioError) as e:
        checkpoint.check_identity(folder, checkpoint.run_identity(resolved, {}, np.ones((5, 2))), "s.toml")
    assert e.value.key == "--resume" and "trajectory's samples changed" in str(e.value)
    checkpoint.write_identity(folder, checkpoint.run_identity(resolved, {}))      # older: no trajectory_sha256
    checkpoint.check_identity(folder, checkpoint.run_identity(resolved, {}, np.ones((5, 2))), "s.toml")


def test_info_shows_the_signals_a_scan_connects_on_an_xy_stage(fmus):
    from reflearn.fmi import build as fmubuild
    r = subprocess.run([sys.executable, "-m", "reflearn.cli", "info", str(fmubuild.bundled_fmu("XYStage", 2)), "--json"],
                       capture_output=True, text=True, timeout=300)
    info = json.loads(r.stdout)
    assert info["axes"] == ["x", "y"]
    assert {s["signal"] for s in info["signals"]} >= {"x_r", "y_r", "x", "y", "u_ff_x", "u_ff_y"}
    single = subprocess.run([sys.executable, "-m", "reflearn.cli", "info", "bundled:PiezoStage", "--json"],
                            capture_output=True, text=True, timeout=300)
    assert "axes" not in json.loads(single.stdout)
