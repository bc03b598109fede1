"""`reflearn trial`: learning on a real stage from recorded files.

"The hardware" is the bundled PiezoStage FMU run outside reflearn's master, by fmpy's
simulate_fmu with an input table read from the wave-generator file that reflearn wrote
(scripts/simulated_stage.py, the stage of docs/real-stage.md's worked example). Its recording is
written the way a vendor's data recorder might: other column names, position in metres, twice
the sample rate (sample and hold), started 37 recorder samples after the wave generator, a few
header lines, ';' as delimiter; or as a .mat file in other units.
"""
import json
import shutil
import subprocess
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
from simulated_stage import LATE, STATE_FILE, TS, play  # noqa: E402  (the worked example's stage, docs/real-stage.md)

TRIAL_SCENARIO = REPO / "scenarios" / "trial_hybrid.toml"
# the same shortened task and DNN settings in `reflearn run scenarios/hybrid.toml` and in the trials
SHORT = ["trajectory.duration=0.5", "dnn.train_seeds=[1, 2]", "dnn.train_duration=1.0", "dnn.epochs=10",
         "dnn.patience=5"]
MAT_COLUMNS = ['trial.recording.time={name="tt", unit="ms"}', 'trial.recording.x={name="xpos", unit="nm"}',
               'trial.recording.x_r={name="xset", unit="mm"}', 'trial.recording.u={name="drive", unit="V"}']


def sets(overrides):
    return [a for o in overrides for a in ("--set", o)]


def hybrid_run_e_rms(workdir: Path) -> list[float]:
    """`reflearn run scenarios/hybrid.toml`, shortened like the trials: Hybrid's e_rms per iteration."""
    over = SHORT + [f'run.out="{workdir / "run"}"']
    root = run_scenario(scenario.load(REPO / "scenarios" / "hybrid.toml", over), quiet=True)
    return [it["e_rms"] for it in json.loads((root / "metrics.json").read_text())["methods"]["Hybrid"]["iterations"]]


def trial_loop(work: Path, suffix: str, extra=(), trials=10) -> list[float]:
    """excite -> recordings -> train --from-recordings -> start -> `trials` updates; Hybrid's e_rms per trial."""
    s = sets(SHORT + list(extra))
    exc, out = work / "excite", work / "trials"
    assert main(["trial", "excite", str(TRIAL_SCENARIO), "--out", str(exc)] + s) == 0
    for seed in (1, 2):    # collect() runs every training trajectory with the plant's noise seed (1)
        play(exc / f"seed_{seed:04d}.txt", 1, exc / "recordings" / f"seed_{seed:04d}{suffix}")
    assert main(["train", str(TRIAL_SCENARIO), "--from-recordings", str(exc)] + s) == 0
    assert main(["trial", "start", str(TRIAL_SCENARIO), "--out", str(out), "--model", str(exc / "model")] + s) == 0
    for j in range(1, trials + 1):
        rec = play(out / "Hybrid" / f"reference_{j:03d}.txt", j, work / f"rec_{j:03d}{suffix}")
        assert main(["trial", "update", str(out), str(rec)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())["methods"]["Hybrid"]
    assert all(abs(info["offset_s"] - LATE * TS / 2) < 1e-12 for info in metrics["trials"])
    return [it["e_rms"] for it in metrics["iterations"]]


@pytest.fixture(scope="module")
def run_reference(fmus, tmp_path_factory):
    work = tmp_path_factory.mktemp("run")
    import os
    cwd = os.getcwd()
    os.chdir(work)            # the run's DNN goes to models/ under here
    try:
        return hybrid_run_e_rms(work)
    finally:
        os.chdir(cwd)


def test_hybrid_trials_from_csv_recordings_match_reflearn_run(run_reference, tmp_path, capsys):
    """The issue's end-to-end test: 10 trials of Hybrid, within 5 % of `reflearn run`'s e_rms per iteration."""
    got = trial_loop(tmp_path, ".csv")
    want = run_reference
    assert len(got) == len(want) == 10
    rel = [abs(a / b - 1) for a, b in zip(got, want)]
    with capsys.disabled():
        print("\ne_rms per iteration, trial / run [um]:", ", ".join(f"{a:.5g}/{b:.5g}" for a, b in zip(got, want)))
    assert max(rel) < 0.05, rel
    assert got[-1] < want[0] / 10          # it learnt: down to the noise floor
    report = (tmp_path / "trials" / "report.md").read_text()
    assert "## Trials" in report and "+1.85" in report and "plots/convergence.png" in report
    assert (tmp_path / "trials" / "plots" / "convergence.png").exists()
    capsys.readouterr()
    assert main(["trial", "status", str(tmp_path / "trials")]) == 0
    assert "expects the recording of trial 11" in capsys.readouterr().out


def test_the_same_loop_through_mat_recordings(run_reference, tmp_path, capsys):
    got = trial_loop(tmp_path, ".mat", MAT_COLUMNS)
    rel = [abs(a / b - 1) for a, b in zip(got, run_reference)]
    with capsys.disabled():
        print("\ne_rms per iteration, .mat trial / run [um]:", ", ".join(f"{a:.5g}/{b:.5g}"
                                                                       for a, b in zip(got, run_reference)))
    assert max(rel) < 0.05, rel


# ---------------- refusals: each leaves DIR as it was ----------------

ONLINE = SHORT + ['method.generator="identity"']


@pytest.fixture(scope="module")
def two_trials(fmus, tmp_path_factory):
    """A trial folder of the online learner (x_r = x_d first) after 2 trials."""
    work = tmp_path_factory.mktemp("two")
    out = work / "trials"
    assert main(["trial", "start", str(TRIAL_SCENARIO), "--out", str(out)] + sets(ONLINE)) == 0
    for j in (1, 2):
        assert main(["trial", "update", str(out), str(play(out / "Hybrid" / f"reference_{j:03d}.txt", j,
                                                           work / f"rec_{j:03d}.csv"))]) == 0
    return work


@pytest.fixture
def folder(two_trials, tmp_path):
    shutil.copytree(two_trials, tmp_path / "w")
    return tmp_path / "w"


def refused(folder, rec, capsys, *words, code=1):
    before = folder_digest(folder / "trials")
    capsys.readouterr()
    rc = main(["trial", "update", str(folder / "trials"), str(rec)])
    err = capsys.readouterr().err
    assert rc == code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and str(rec) in lines[0] and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], lines[0]
    if code == 1:
        assert folder_digest(folder / "trials") == before
    return lines[0]


def third(folder, edit=None, name="rec_003.csv", **kw):
    return play(folder / "trials" / "Hybrid" / "reference_003.txt", 3, folder / name, edit=edit, **kw)


def _at(cols, key, i, value):
    cols[key] = cols[key].astype(float).copy()
    cols[key][i] = value


@pytest.mark.parametrize("what,column,words", [("nan", "pos", "NaN at line 1005"), ("inf", "pos", "Inf at line 1005"),
                                               ("nan", "volt", "NaN at line 1005")])
def test_nan_and_inf_are_refused(folder, capsys, what, column, words):
    rec = third(folder, lambda c: _at(c, column, 1000, float(what)))
    refused(folder, rec, capsys, f"column {column!r}", words)


def test_a_gap_in_time_and_an_empty_cell_are_refused(folder, capsys):
    def gap(c):
        for k in c:
            c[k] = np.delete(c[k], np.arange(500, 520))
    refused(folder, third(folder, gap), capsys, "column 't'", "a gap of 1.05 ms after line 504")
    rec = third(folder, name="empty.csv")
    lines = rec.read_text().splitlines()
    lines[700] = ";".join(lines[700].split(";")[:2] + ["", lines[700].split(";")[3]])
    rec.write_text("\n".join(lines) + "\n")
    refused(folder, rec, capsys, "column 'pos'", "no value at line 701: a gap")


def test_a_saturated_sensor_is_refused(folder, capsys):
    def clip(c):
        c["pos"] = np.minimum(c["pos"], 45.0)
    refused(folder, third(folder, clip), capsys, "column 'pos'", "(its maximum)", "saturated")


def test_a_recording_shorter_than_the_reference_is_refused(folder, capsys):
    def cut(c):
        for k in c:
            c[k] = c[k][:7000]
    refused(folder, third(folder, cut), capsys, "column 'pos'", "shorter than the reference")
    # long enough, but it ends before the reference does once aligned
    def cut_end(c):
        for k in c:
            c[k] = c[k][:len(c[k]) - 150]
    refused(folder, third(folder, cut_end, name="end.csv"), capsys, "column 'pos'", "shorter than the reference",
            "trigger offset +1.85 ms")


def test_the_same_recording_twice_and_an_older_trial_are_refused(folder, capsys):
    expects = "expects the recording of trial 3 of Hybrid"
    refused(folder, folder / "rec_002.csv", capsys, "the same file as the recording of trial 2", expects)
    old = play(folder / "trials" / "Hybrid" / "reference_001.txt", 7, folder / "old.csv")   # trial 1's reference, replayed
    refused(folder, old, capsys, "column 'target'", "the reference of trial 1, an older trial", expects)


def test_the_same_data_in_another_file_is_refused(folder, capsys):
    src = (folder / "rec_002.csv").read_text().splitlines()
    copy = folder / "rec_002_again.csv"
    copy.write_text("\n".join(["# exported again"] + src) + "\n")       # other bytes, the same data
    refused(folder, copy, capsys, "the same data as the recording of trial 2")


@pytest.mark.parametrize("late", [300, -300])
def test_a_trigger_offset_beyond_the_window_is_refused(folder, capsys, late):
    rec = third(folder, late=late)
    refused(folder, rec, capsys, "column 'target'", f"trigger offset {late * TS / 2 * 1e3:+.4g} ms",
            "beyond the window of +-5 ms")


def test_error_growth_hands_back_the_best_reference(folder, capsys):
    trials = folder / "trials"
    before = folder_digest(trials)
    rec = third(folder, parameters={"dist_amp": 5.0, "dist_freq": 80.0})     # something shook the stage
    line = refused(folder, rec, capsys, "column 'pos'", "grew beyond 2 x the best so far", "trial 2", code=3)
    assert "reference_004.txt" in line
    proposed = np.loadtxt(trials / "Hybrid" / "reference_003.txt")     # what the learner made of trial 2
    played2 = np.genfromtxt(trials / "Hybrid" / "iter_002.csv", delimiter=",", names=True)["x_r"]   # the best trial
    handed = np.loadtxt(trials / "Hybrid" / "reference_004.txt")
    lead = int(0.005 / TS)
    assert np.allclose(handed[lead:-lead], played2, atol=1e-5)          # the best trial's reference, not a new one
    assert not np.allclose(proposed[lead:-lead], played2, atol=1e-3)
    after = folder_digest(trials)
    changed = {k for k in before if before[k] != after.get(k)}
    assert changed <= {"metrics.json", "report.md", "derived.json", "Hybrid/state.json",
                       "Hybrid/final_reference.csv"} | {
        k for k in before if k.startswith("plots/")}, changed
    assert "Hybrid/iter_003.csv" in after                          # the trial itself is kept
    capsys.readouterr()
    assert main(["trial", "status", str(trials)]) == 0
    assert "stopped" in capsys.readouterr().out
    # and a stopped method takes no more recordings
    refused_state = folder_digest(trials)
    assert main(["trial", "update", str(trials), str(third(folder, name="more.csv"))]) == 1
    assert folder_digest(trials) == refused_state


# ---------------- alignment, limits, the scenario ----------------

def test_a_recorder_started_early_is_aligned_and_a_mat_file_with_other_names_refused(folder, capsys):
    rec = play(folder / "trials" / "Hybrid" / "reference_003.txt", 3, folder / "rec_003.mat", late=-45)
    trials = folder / "trials"
    meta = json.loads((trials / "trial.json").read_text())
    assert meta["scenario"]["trial"]["recording"]["x"]["name"] == "pos"
    # the folder's scenario names CSV columns: a .mat with other names is refused, naming the variable
    refused(folder, rec, capsys, "column 't'", "no such variable (variables: tt, xpos")
    rec = third(folder, late=-45)
    assert main(["trial", "update", str(trials), str(rec)]) == 0
    info = json.loads((trials / "metrics.json").read_text())["methods"]["Hybrid"]["trials"][-1]
    assert info["lag_samples"] == -45 and abs(info["offset_s"] + 45 * TS / 2) < 1e-12


def test_references_are_clamped_to_the_stroke_and_rate_and_the_report_says_where(fmus, tmp_path, capsys):
    out = tmp_path / "trials"
    over = ONLINE + ["trial.limits.stroke=[0.0, 50.0]", "trial.limits.max_rate=600.0"]
    capsys.readouterr()
    assert main(["trial", "start", str(TRIAL_SCENARIO), "--out", str(out)] + sets(over)) == 0
    said = capsys.readouterr().out
    assert "clamped to the stroke limit at" in said and "to the rate limit at" in said
    table = np.loadtxt(out / "Hybrid" / "reference_001.txt")
    assert table.max() <= 50.0 and table.min() >= 0.0
    assert np.max(np.abs(np.diff(table))) <= 600.0 * TS + 1e-5
    x_d = np.load(out / "trajectory.npz")["x_d"]
    assert x_d.max() > 55                                     # the task itself goes further
    rec = play(out / "Hybrid" / "reference_001.txt", 1, tmp_path / "rec_001.csv")
    assert main(["trial", "update", str(out), str(rec)]) == 0
    assert "No reference was clamped" not in (out / "report.md").read_text()
    assert "clamped to the stroke limit" in (out / "report.md").read_text()
    nxt = np.loadtxt(out / "Hybrid" / "reference_002.txt")
    assert nxt.max() <= 50.0 and np.max(np.abs(np.diff(nxt))) <= 600.0 * TS + 1e-5


def test_start_refuses_an_existing_folder_and_update_a_folder_that_is_not_one(two_trials, tmp_path, capsys):
    before = folder_digest(two_trials / "trials")
    assert main(["trial", "start", str(TRIAL_SCENARIO), "--out", str(two_trials / "trials")] + sets(ONLINE)) == 1
    assert "already holds a trial (Hybrid: 2 trials, learning)" in capsys.readouterr().err
    assert folder_digest(two_trials / "trials") == before
    assert main(["trial", "update", str(tmp_path), str(two_trials / "rec_001.csv")]) == 1
    assert "not a trial folder" in capsys.readouterr().err


def test_trial_scenarios_are_checked_and_need_no_plant(tmp_path):
    resolved = scenario.load(TRIAL_SCENARIO)
    assert resolved.plant is None
    assert resolved.trial.recording.columns["x"] == scenario.RecordedColumn(name="pos", unit="m", scale=1e6)
    assert resolved.trial.lead_in == resolved.trial.trigger_window == 0.005
    for bad, key in ((['trial.recording.x={name="pos", unit="furlong"}'], "trial.recording.x.unit"),
                     (["trial.limits.stroke=[10.0, 0.0]"], "trial.limits.stroke"),
                     (["trial.limits.speed=3.0"], "trial.limits.speed"),
                     (['trial.recording.q="z"'], "trial.recording.q"),
                     (['trial.recording.x={name="v", unit="V"}'], "trial.recording.x.scale")):
        with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
            scenario.load(TRIAL_SCENARIO, bad)
    with pytest.raises(ScenarioError, match="names no plant FMU: use `reflearn trial`"):
        run_scenario(resolved, file=TRIAL_SCENARIO, quiet=True)


def test_without_a_recorded_set_point_the_offset_must_be_known(fmus, tmp_path, capsys):
    """Position alone cannot tell the trigger offset from the loop's lag: measured on this stage, matching x
    to x_d put the offset 32 recorder samples (1.6 ms) early, and the learner then learnt to lead by that."""
    position_only = ['trial.recording={time={name="t"}, x={name="pos", unit="m"}}']
    with pytest.raises(ScenarioError, match=r"trial\.recording\.x_r: missing: the recorded set point is needed"):
        scenario.load(TRIAL_SCENARIO, position_only)
    known = ['trial.recording={time={name="t"}, x={name="pos", unit="m"}, offset=%r}' % (LATE * TS / 2)]
    out = tmp_path / "trials"
    assert main(["trial", "start", str(TRIAL_SCENARIO), "--out", str(out)] + sets(ONLINE + known)) == 0
    ref = tmp_path / "ref"
    assert main(["trial", "start", str(TRIAL_SCENARIO), "--out", str(ref)] + sets(ONLINE)) == 0
    for j in (1, 2):
        for d in (out, ref):
            assert main(["trial", "update", str(d), str(play(d / "Hybrid" / f"reference_{j:03d}.txt", j,
                                                             tmp_path / f"{d.name}_{j}.csv"))]) == 0
    a, b = (json.loads((d / "metrics.json").read_text())["methods"]["Hybrid"] for d in (out, ref))
    assert [t["aligned_on"] for t in a["trials"]] == ["trial.recording.offset"] * 2
    assert [t["lag_samples"] for t in b["trials"]] == [LATE, LATE]
    assert np.allclose([i["e_rms"] for i in a["iterations"]], [i["e_rms"] for i in b["iterations"]], rtol=1e-9)


def test_a_generator_fmu_runs_isolated_on_a_real_stage_too(fmus, tmp_path):
    """generator = "fmu" in a trial scenario: a crash in the vendor's generator is one line and exit 1
    (the FMU runs in a child process, as in `reflearn run`), and no trial folder is started."""
    import subprocess
    import sys
    from reflearn.fmi.build import build_folder
    gen = build_folder(REPO / "tests" / "broken_fmus" / "SegfaultGenerator", tmp_path / "fmus", (2,))[0]
    out = tmp_path / "trials"
    proc = subprocess.run([sys.executable, "-m", "reflearn.cli", "trial", "start", str(TRIAL_SCENARIO), "--out", str(out)]
                          + sets(ONLINE + ['method.generator="fmu"', f'method.generator_fmu="{gen}"']),
                          capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert "killed by SIGSEGV" in proc.stderr and proc.stderr.strip().count("\n") == 0
    assert not list(out.rglob("reference_*.txt"))


def test_the_simulated_stage_keeps_its_state_between_trials_in_a_state_file(fmus, in_tmp):
    """--state: trial 1 is the stage from rest (as without it); trial 2 starts where trial 1 left it (its
    hysteresis, creep, servo and noise stream), so the same table is tracked otherwise; the file's time runs on."""
    t = np.arange(3000) * TS
    table = np.where(t < 0.02, 0.0, 10 - 10 * np.cos(2 * np.pi * 50 * t))
    np.savetxt(in_tmp / "table.txt", table)
    read = lambda f: np.genfromtxt(f, delimiter=";", skip_header=4)[:, 2]     # noqa: E731  (pos [m])
    rest = read(play(in_tmp / "table.txt", 1, in_tmp / "rest.csv"))
    first = read(play(in_tmp / "table.txt", 1, in_tmp / "one.csv", state=in_tmp / "stage.npz"))
    with np.load(in_tmp / "stage.npz") as z:
        t1 = float(z["time"])
    second = read(play(in_tmp / "table.txt", 1, in_tmp / "two.csv", state=in_tmp / "stage.npz"))
    with np.load(in_tmp / "stage.npz") as z:
        assert float(z["time"]) == pytest.approx(2 * t1) and t1 > t[-1]
    assert np.array_equal(first, rest)
    assert np.max(np.abs(second - first)) * 1e6 > 0.1          # um: the stage did not start from rest
    # its command line keeps the stage by default (in the recording's folder), and --reset plays from rest
    script = [sys.executable, str(REPO / "scripts" / "simulated_stage.py"), str(in_tmp / "table.txt")]
    (in_tmp / "cli").mkdir()
    for name in ("one.csv", "two.csv"):
        subprocess.run(script + [str(in_tmp / "cli" / name), "--seed", "1"], check=True, capture_output=True)
    subprocess.run(script + [str(in_tmp / "cli" / "rest.csv"), "--seed", "1", "--reset"], check=True)
    assert (in_tmp / "cli" / STATE_FILE).exists()
    assert np.array_equal(read(in_tmp / "cli" / "two.csv"), second)
    assert np.array_equal(read(in_tmp / "cli" / "rest.csv"), rest)


# ---------------- the stage's DNN fine-tuned on its own trials ----------------

def test_the_recordings_dnn_learns_from_the_stages_trial_folders(two_trials, tmp_path, capsys):
    """`train --from-recordings EXC --from-runs TRIALS`: the stage's DNN trained with the kept trial of each
    learning method of its trial folders added, into EXC/model+runs-HASH; its first trial on that task is better
    than the recordings' DNN alone; a plant's run folder or a trial folder of another table rate is refused."""
    s = sets(SHORT)
    exc = tmp_path / "excite"
    assert main(["trial", "excite", str(TRIAL_SCENARIO), "--out", str(exc)] + s) == 0
    for seed in (1, 2):
        play(exc / f"seed_{seed:04d}.txt", 1, exc / "recordings" / f"seed_{seed:04d}.csv")
    assert main(["train", str(TRIAL_SCENARIO), "--from-recordings", str(exc)] + s) == 0
    trials = two_trials / "trials"
    capsys.readouterr()
    assert main(["train", str(TRIAL_SCENARIO), "--from-recordings", str(exc), "--from-runs", str(trials)] + s) == 0
    tuned = Path(capsys.readouterr().out.split()[-1])
    assert tuned.parent == exc and tuned.name.startswith("model+runs-")
    key = json.loads((tuned / "model.json").read_text())["key"]
    assert key["from_runs"]["iterations"] == 1 and key["recordings_data_sha256"]
    firsts = {}
    for model in (exc / "model", tuned):
        out = tmp_path / f"start_{model.name}"
        assert main(["trial", "start", str(TRIAL_SCENARIO), "--out", str(out), "--model", str(model)] + s) == 0
        rec = play(out / "Hybrid" / "reference_001.txt", 1, tmp_path / f"rec_{model.name}.csv")
        assert main(["trial", "update", str(out), str(rec)]) == 0
        firsts[model.name] = json.loads((out / "metrics.json").read_text())["methods"]["Hybrid"]["iterations"][0]
    assert firsts[tuned.name]["e_rms"] < firsts["model"]["e_rms"], firsts
    capsys.readouterr()
    other = tmp_path / "other_rate"
    shutil.copytree(trials, other)
    data = json.loads((other / "scenario.json").read_text())
    data["trial"]["sample_time"] = 5e-5
    (other / "scenario.json").write_text(json.dumps(data))
    assert main(["train", str(TRIAL_SCENARIO), "--from-recordings", str(exc), "--from-runs", str(other)] + s) == 1
    assert "played at 5e-05 s, the model is trained at 0.0001 s" in capsys.readouterr().err
