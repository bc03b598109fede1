"""`reflearn trial` on a scan (two axes x and y): the bundled XYStage FMU plays the stage.

scripts/simulated_stage.py plays the two wave-generator tables of a trial (reference_NNN_x.txt,
reference_NNN_y.txt) on the XYStage FMU with fmpy.simulate_fmu, outside reflearn's master, and
writes one recording with both axes' columns (t;target;pos;volt;target_y;pos_y;volt_y, in s, m, m,
V), at twice the table rate, started 37 recorder samples after the wave generators: one trigger for
both channels. The raster of scenarios/trial_raster_xy.toml is shortened to 6 lines.
"""
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from reflearn import scenario
from reflearn.cli import main
from reflearn.master import run_scenario
from reflearn.scenario import ScenarioError
from reflearn.trial.state import folder_digest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))
from simulated_stage import LATE, TS, play  # noqa: E402

SCENARIO = REPO / "scenarios" / "trial_raster_xy.toml"
METHOD = "RBFNN_per_axis"          # the method's folder
SHORT = ["trajectory.scan.lines=6"]
TRIALS = 6


def sets(overrides):
    return [a for o in overrides for a in ("--set", o)]


def tables_of(out: Path, j: int) -> list[Path]:
    return [out / METHOD / f"reference_{j:03d}_{a}.txt" for a in ("x", "y")]


def play_trial(out: Path, j: int, rec: Path, **kw) -> Path:
    return play(tables_of(out, j), j, rec, **kw)


@pytest.fixture(scope="module")
def trials(fmus, tmp_path_factory):
    """start -> TRIALS x (play both tables on the XYStage -> one recording -> update)."""
    work = tmp_path_factory.mktemp("xy")
    out = work / "trials"
    assert main(["trial", "start", str(SCENARIO), "--out", str(out)] + sets(SHORT)) == 0
    for j in range(1, TRIALS + 1):
        assert main(["trial", "update", str(out), str(play_trial(out, j, work / f"rec_{j:03d}.csv"))]) == 0
    return work


def test_the_contour_error_falls_over_trials_and_matches_reflearn_run(trials, tmp_path, capsys):
    out = trials / "trials"
    metrics = json.loads((out / "metrics.json").read_text())["methods"]["RBFNN per axis"]
    got = [it["e_rms"] for it in metrics["iterations"]]
    per_axis = {a: [it["axes"][a]["e_rms"] for it in metrics["iterations"]] for a in ("x", "y")}
    # the same task simulated by `reflearn run` (identity + RBFNN per axis on the XYStage, noise seed j in iteration j)
    run_file = tmp_path / "run.toml"
    raster = (REPO / "scenarios" / "raster_xy.toml").read_text()
    run_file.write_text(raster[:raster.index("[[method]]")] + '[[method]]\nname = "RBFNN per axis"\n'
                        'generator = "identity"\nlearner = "rbfnn"\n')
    over = SHORT + [f"run.iterations={TRIALS}", f'run.out="{tmp_path / "run"}"']
    root = run_scenario(scenario.load(run_file, over), file=run_file, quiet=True)
    want = [it["e_rms"] for it in json.loads((root / "metrics.json").read_text())["methods"]["RBFNN per axis"]["iterations"]]
    assert len(got) == TRIALS
    assert all(b < a for a, b in zip(got, got[1:])), got
    assert got[-1] < got[0] / 10
    for a in ("x", "y"):
        assert per_axis[a][-1] < per_axis[a][0] / 5, (a, per_axis[a])
    assert max(abs(a / b - 1) for a, b in zip(got, want)) < 0.005      # measured: 0.21 %
    assert all(abs(info["offset_s"] - LATE * TS / 2) < 1e-12 and info["aligned_on"] == "target, target_y"
               for info in metrics["trials"])


def test_tables_per_axis_within_the_limits_and_the_report_per_axis(trials, capsys):
    out = trials / "trials"
    resolved = scenario.load(SCENARIO, SHORT)
    lo, hi = resolved.trial.limits.stroke
    rate = resolved.trial.limits.max_rate
    for j in range(1, TRIALS + 2):
        for p in tables_of(out, j):
            for suffix in (".txt", ".csv", ".mat"):
                assert p.with_suffix(suffix).exists(), p.with_suffix(suffix)
            v = np.loadtxt(p)
            assert lo <= v.min() and v.max() <= hi and np.max(np.abs(np.diff(v))) <= rate * TS + 1e-5
    assert not list((out / METHOD).glob("reference_*[0-9].txt"))        # no single-axis table
    assert "y_r [um]" in (out / METHOD / "reference_001_y.csv").read_text().splitlines()[0]
    head = (out / METHOD / "iter_001.csv").read_text().splitlines()[0].split(",")
    assert head == ["time", "x_d", "x_r", "u_ff_x", "x", "y_d", "y_r", "u_ff_y", "y"]
    final = (out / METHOD / "final_reference.csv").read_text().splitlines()[0].split(",")
    assert final == ["time", "x_r", "u_ff_x", "y_r", "u_ff_y"]
    report = (out / "report.md").read_text()
    assert "e_rms x" in report and "e_rms y" in report and "contour e_rms [um] | e_rms x [um] | e_rms y [um]" in report
    for png in ("path_xy.png", "error.png", "convergence.png"):
        assert (out / "plots" / png).exists() and f"plots/{png}" in report
    capsys.readouterr()
    assert main(["trial", "status", str(out)]) == 0
    said = capsys.readouterr().out
    assert f"expects the recording of trial {TRIALS + 1}" in said and "reference_007_x.txt and" in said
    assert "last per axis: x " in said


# ---------------- refusals: each leaves DIR as it was ----------------

@pytest.fixture
def folder(trials, tmp_path):
    shutil.copytree(trials, tmp_path / "w")
    return tmp_path / "w"


def refused(folder, rec, capsys, *words):
    before = folder_digest(folder / "trials")
    capsys.readouterr()
    rc = main(["trial", "update", str(folder / "trials"), str(rec)])
    err = capsys.readouterr().err
    assert rc == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and str(rec) in lines[0] and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], lines[0]
    assert folder_digest(folder / "trials") == before
    return lines[0]


def test_a_recording_without_the_y_column_is_refused(folder, capsys):
    rec = play_trial(folder / "trials", TRIALS + 1, folder / "no_y.csv")
    rec.write_text(rec.read_text().replace(";pos_y;", ";position_2;"))     # axis y's position under another name
    refused(folder, rec, capsys, "column 'pos_y'", "not found in any header line")


def test_axis_y_saturated_or_an_older_trial_replayed_is_refused(folder, capsys):
    out = folder / "trials"
    def clip_y(c):
        c["pos_y"] = np.minimum(c["pos_y"], 40.0)          # um: axis y's sensor clipped
    refused(folder, play_trial(out, TRIALS + 1, folder / "sat.csv", edit=clip_y), capsys, "column 'pos_y'",
            "(its maximum)", "saturated")
    old = play(tables_of(out, 1), 99, folder / "old.csv")         # trial 1's tables, played again
    refused(folder, old, capsys, "columns 'target', 'target_y'", "the reference of trial 1, an older trial",
            f"expects the recording of trial {TRIALS + 1}")


def test_a_mat_recording_of_both_axes_with_the_recorder_started_early(folder):
    out = folder / "trials"
    mat = ['trial.recording={time={name="tt", unit="ms"}, x={name="xpos", unit="nm"}, x_r={name="xset", unit="mm"}, '
           'u="drive", y={name="ypos", unit="nm"}, y_r={name="yset", unit="mm"}, u_y="drive_y"}']
    d = folder / "mat"
    assert main(["trial", "start", str(SCENARIO), "--out", str(d)] + sets(SHORT + mat)) == 0
    assert main(["trial", "update", str(d), str(play_trial(d, 1, folder / "rec.mat", late=-45))]) == 0
    info = json.loads((d / "metrics.json").read_text())["methods"]["RBFNN per axis"]["trials"][0]
    assert info["lag_samples"] == -45 and info["aligned_on"] == "xset, yset"
    a = json.loads((d / "metrics.json").read_text())["methods"]["RBFNN per axis"]["iterations"][0]["e_rms"]
    b = json.loads((out / "metrics.json").read_text())["methods"]["RBFNN per axis"]["iterations"][0]["e_rms"]
    assert abs(a / b - 1) < 0.02          # trial 1 again: the same reference, other files and offset


# ---------------- the scenario ----------------

def test_recording_columns_are_checked_per_axis(tmp_path, capsys):
    resolved = scenario.load(SCENARIO)
    assert resolved.axes.multi and resolved.plant is None
    assert resolved.trial.recording.columns["y"] == scenario.RecordedColumn(name="pos_y", unit="m", scale=1e6)
    single = REPO / "scenarios" / "trial_hybrid.toml"
    for file, bad, key, words in (
            (single, ['trial.recording.y="pos_y"'], "trial.recording.y", "a column of axis y"),
            (single, ['trial.recording.y_r="target_y"'], "trial.recording.y_r", "has axis x only"),
            (SCENARIO, ['trial.recording={time="t", x={name="pos", unit="m"}, x_r={name="target", unit="m"}}'],
             "trial.recording.y", "missing: the column of the measured position of axis y"),
            (SCENARIO, ['trial.recording.u_y={name="volt_y", unit="m"}'], "trial.recording.u_y.unit", "V"),
            (SCENARIO, ['trial.recording.y={name="pos_y", unit="furlong"}'], "trial.recording.y.unit", "um")):
        with pytest.raises(ScenarioError, match=key.replace(".", r"\.")) as e:
            scenario.load(file, bad)
        assert words in str(e.value), e.value
    # a scan's DNN comes per axis from a model folder (x/, y/)
    dnn = SHORT + ['method.generator="dnn"']
    capsys.readouterr()
    assert main(["trial", "start", str(SCENARIO), "--out", str(tmp_path / "d"), "--model", str(tmp_path)]
                + sets(dnn)) != 0
    assert "no model of axis x, y" in capsys.readouterr().err
    assert not (tmp_path / "d" / "trial.json").exists()


# ---------------- the DNN per axis from recordings: excite -> record -> train --from-recordings ----------------

EXCITE = ["trajectory.scan.lines=4", "dnn.train_seeds=[1,2]", "dnn.train_duration=1.0", "dnn.epochs=8"]
DNN = ['method.generator="dnn"']          # the scan's method as a Hybrid per axis: DNN + RBFNN


def record_seed(exc: Path, seed: int, rec: Path | None = None, **kw) -> Path:
    """Both tables of an excitation seed played together on the XYStage: one recording (noise seed 1, as
    collect_axes runs every training trajectory with the plant's noise seed)."""
    return play([exc / f"seed_{seed:04d}_{a}.txt" for a in ("x", "y")], 1,
                rec or exc / "recordings" / f"seed_{seed:04d}.csv", **kw)


@pytest.fixture(scope="module")
def excited(fmus, tmp_path_factory):
    """trial excite -> each seed's two tables on the XYStage -> one recording per seed -> train --from-recordings."""
    work = tmp_path_factory.mktemp("excite_xy")
    exc = work / "excite"
    assert main(["trial", "excite", str(SCENARIO), "--out", str(exc)] + sets(EXCITE)) == 0
    for seed in (1, 2):
        record_seed(exc, seed)
    assert main(["train", str(SCENARIO), "--from-recordings", str(exc)] + sets(EXCITE + DNN)) == 0
    return exc


def first_trials(scen_sets, out: Path, work: Path, extra=(), trials=2) -> list[float]:
    assert main(["trial", "start", str(SCENARIO), "--out", str(out)] + sets(scen_sets) + list(extra)) == 0
    for j in range(1, trials + 1):
        assert main(["trial", "update", str(out), str(play_trial(out, j, work / f"{out.name}_{j:03d}.csv"))]) == 0
    return [it["e_rms"] for it in json.loads((out / "metrics.json").read_text())["methods"]["RBFNN per axis"]["iterations"]]


def test_excite_writes_a_table_per_axis_of_each_seeds_2d_nurbs_within_the_limits(excited):
    from reflearn.dnn.data import SCAN_TRAINING, training_trajectory
    resolved = scenario.load(SCENARIO, EXCITE)
    lo, hi = resolved.trial.limits.stroke
    rate = resolved.trial.limits.max_rate
    meta = json.loads((excited / "excite.json").read_text())
    assert meta["axes"] == ["x", "y"] and meta["training_runs"] == SCAN_TRAINING
    assert [e["tables"] for e in meta["tables"]] == [[f"seed_{s:04d}_{a}.txt" for a in ("x", "y")] for s in (1, 2)]
    assert [e["recording"] for e in meta["tables"]] == ["recordings/seed_0001.csv", "recordings/seed_0002.csv"]
    assert not list(excited.glob("seed_*[0-9].txt"))          # no single-axis table
    lead = int(round(resolved.trial.lead_in / TS))
    for seed in (1, 2):
        _, xy = training_trajectory(seed, 1.0, TS, resolved.axes)   # the data the simulated DNN per axis trains on
        for i, a in enumerate(("x", "y")):
            v = np.loadtxt(excited / f"seed_{seed:04d}_{a}.txt")
            assert lo <= v.min() and v.max() <= hi and np.max(np.abs(np.diff(v))) <= rate * TS + 1e-5
            core = v[lead:lead + len(xy)]
            inside = (xy[:, i] > lo + 0.5) & (xy[:, i] < hi - 0.5)
            assert np.max(np.abs(core - xy[:, i])[inside]) < 1e-4, (seed, a)
    assert "y_r [um]" in (excited / "seed_0001_y.csv").read_text().splitlines()[0]


def test_train_from_recordings_writes_a_model_per_axis_reused_while_its_key_matches(excited, tmp_path, capsys):
    keys = {}
    for a in ("x", "y"):
        meta = json.loads((excited / "model" / a / "model.json").read_text())
        assert meta["axis"] == a and meta["key"]["axis"] == a and meta["key"]["source"] == "recordings"
        assert len(meta["key"]["recordings_data_sha256"]) == 2 and [r["seed"] for r in meta["recordings"]] == [1, 2]
        assert all(r["aligned_on"] == "target, target_y" and abs(r["offset_s"] - LATE * TS / 2) < 1e-12
                   for r in meta["recordings"])
        keys[a] = meta["key"]
    assert {k: v for k, v in keys["x"].items() if k != "axis"} == {k: v for k, v in keys["y"].items() if k != "axis"}
    # the same recordings again: both models reused, not retrained
    before = {a: (excited / "model" / a / "model.json").read_bytes() for a in ("x", "y")}
    capsys.readouterr()
    assert main(["train", str(SCENARIO), "--from-recordings", str(excited)] + sets(EXCITE + DNN)) == 0
    assert "training the DNN" not in capsys.readouterr().err
    assert all((excited / "model" / a / "model.json").read_bytes() == before[a] for a in ("x", "y"))
    # another recording of seed 2 (other noise): the models are stale, refused, left as they were
    stale = tmp_path / "stale"
    shutil.copytree(excited, stale)
    play([stale / f"seed_0002_{a}.txt" for a in ("x", "y")], 7, stale / "recordings" / "seed_0002.csv")
    assert main(["train", str(SCENARIO), "--from-recordings", str(stale)] + sets(EXCITE + DNN)) == 1
    err = capsys.readouterr().err
    assert f"{stale / 'model' / 'x'}: trained on a different recordings_data_sha256" in err and "--force" in err, err
    assert (stale / "model" / "x" / "model.json").read_bytes() == before["x"]


def test_a_recording_without_y_or_tables_of_other_axes_are_refused(excited, tmp_path, capsys):
    bad = tmp_path / "bad"
    shutil.copytree(excited, bad, ignore=shutil.ignore_patterns("model"))
    rec = bad / "recordings" / "seed_0002.csv"
    rec.write_text(rec.read_text().replace(";pos_y;", ";position_2;"))     # axis y's position under another name
    capsys.readouterr()
    assert main(["train", str(SCENARIO), "--from-recordings", str(bad)] + sets(EXCITE + DNN)) == 1
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]                  # after the log of seed 1's recording
    assert "Traceback" not in err and last.startswith("reflearn train: error: "), err
    assert str(rec) in last and "column 'pos_y'" in last and "not found" in last, last
    assert not (bad / "model").exists()
    # a single-axis scenario on a scan's tables (and the other way round): refused before training
    single = REPO / "scenarios" / "trial_hybrid.toml"
    assert main(["train", str(single), "--from-recordings", str(excited)] + sets(EXCITE[1:])) == 1
    err = capsys.readouterr().err
    assert "excite.json: tables of axes x, y" in err and "has axes x" in err, err


def test_the_dnn_per_axis_from_recordings_starts_the_hybrid_per_axis_well_below_identity(excited, tmp_path, capsys):
    """trial start --model DIR/model: a DNN per axis as generator, the RBFNN per axis learning on; its first
    trial's contour e_rms against the identity generator's first trial on the same raster."""
    dnn = first_trials(EXCITE + DNN, tmp_path / "dnn", tmp_path, ["--model", str(excited / "model")])
    identity = first_trials(EXCITE, tmp_path / "identity", tmp_path)
    with capsys.disabled():
        print(f"\nraster (4 lines) contour e_rms per trial [um]: DNN per axis + RBFNN {dnn}, identity + RBFNN {identity}")
    model = json.loads((tmp_path / "dnn" / "metrics.json").read_text())["methods"]["RBFNN per axis"]["model"]
    assert model == str((excited / "model").resolve())
    assert dnn[0] < 0.6 * identity[0], (dnn, identity)
    assert dnn[1] < dnn[0]
