"""Runs that survive: checkpoints and resume, refused resumes, and the kept best reference."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from reflearn import scenario
from reflearn.master import run_scenario
from reflearn.scenario import ScenarioError

SCEN = Path(__file__).resolve().parents[1] / "scenarios" / "online.toml"
SETS = ["--set", "run.iterations=5", "--set", "trajectory.duration=4.0"]


def cli(*args, cwd):
    return subprocess.Popen([sys.executable, "-m", "reflearn.cli", "run", str(SCEN), "--quiet", *args], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def final(root: Path):
    m = json.loads((root / "metrics.json").read_text())
    refs = {name: np.genfromtxt(root / name.replace(", ", "_").replace(" ", "_") / "final_reference.csv",
                                delimiter=",", names=True) for name in m["methods"]}
    return {k: v["iterations"] for k, v in m["methods"].items()}, refs


SCAN = ["--set", 'plant.fmu="bundled:XYStage"', "--set", 'trajectory.kind="raster"', "--set",
        "trajectory.scan={lines=8}", "--set", "method.parameters={}"]   # online.toml's disturbance is PiezoStage's


CONTINUOUS = ["--set", "run.reset=false", "--set", "run.return_time=0.02", "--set", 'run.signals="npz"']
REPLAYED = CONTINUOUS + ["--set", "plant.fmu=no_state.fmu"]     # a copy that declares no serializable state (the test
# gives its path)


def _without_serializable_state(fmu: Path, out: Path) -> None:
    """The FMU with canSerializeFMUstate="false" in its modelDescription.xml (its binary unchanged)."""
    import zipfile
    with zipfile.ZipFile(fmu) as z, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as o:
        for item in z.infolist():
            data = z.read(item)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'canSerializeFMUstate="true"', b'canSerializeFMUstate="false"')
                assert b'canSerializeFMUstate="false"' in data
            o.writestr(item, data)


@pytest.mark.parametrize("learner", [[], ["--set", 'method.learner="fmu"'], SCAN, CONTINUOUS, REPLAYED],
                         ids=["python", "c_learner_fmu", "xy_scan_per_axis", "continuous", "continuous_replayed"])
def test_sigkill_in_iteration_3_then_resume_is_bit_identical(fmus, in_tmp, learner):
    """With the C learner FMU the checkpoint holds its serialized FMU state; on a scan, each axis's
    learner's state and the (N, 2) commands; in a continuous run the plant FMU's serialized state, or, for an
    FMU that declares none, the iterations written played again (their .npz files hold every bit)."""
    sets = SETS + learner
    if learner is REPLAYED:     # run isolated, as a vendor's FMU is
        _without_serializable_state(fmus[2], in_tmp / "no_state.fmu")
        sets = SETS + CONTINUOUS + ["--set", f'plant.fmu="{in_tmp / "no_state.fmu"}"']
    whole = cli("--out", "whole", *sets, cwd=in_tmp)
    assert whole.wait() == 0, whole.stderr.read()
    proc = cli("--out", "cut", *sets, cwd=in_tmp)
    ck = in_tmp / "cut" / "checkpoint" / "Online-RBFNN.json"
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if ck.exists() and json.loads(ck.read_text())["iteration"] >= 2:
            break
        time.sleep(0.005)
    os.kill(proc.pid, signal.SIGKILL)          # normally in iteration 3; later on a loaded machine
    proc.wait()
    done = json.loads(ck.read_text())["iteration"]
    assert 2 <= done < 5
    assert not (in_tmp / "cut" / "Online-RBFNN" / f"iter_{done + 2:03d}.csv").exists()
    again = cli("--resume", "cut", *sets, cwd=in_tmp)
    assert again.wait() == 0, again.stderr.read()
    if learner in (CONTINUOUS, REPLAYED):       # what brought the plant back (the CLI runs --quiet: the checkpoint)
        ck_arrays = np.load(next((in_tmp / "cut" / "checkpoint" / "Online-RBFNN").glob("iter_*.npz")))
        assert ("plant_state" in ck_arrays.files) == (learner is CONTINUOUS)
    a_metrics, a_refs = final(in_tmp / "whole")
    b_metrics, b_refs = final(in_tmp / "cut")
    assert a_metrics == b_metrics
    for k in a_refs:
        assert a_refs[k].dtype.names == b_refs[k].dtype.names and len(a_refs[k].dtype.names) == (5 if learner is SCAN
                                                                                                   else 3)
        for c in a_refs[k].dtype.names:
            assert np.array_equal(a_refs[k][c], b_refs[k][c]), (k, c)


def test_resume_with_a_changed_scenario_is_refused(fmus, in_tmp):
    over = ['run.out="r"', "run.iterations=2", "trajectory.duration=0.3"]
    run_scenario(scenario.load(SCEN, over), quiet=True)
    with pytest.raises(ScenarioError, match="scenario changed since the run started: run.iterations"):
        run_scenario(scenario.load(SCEN, over[:1] + ["run.iterations=3", over[2]]), quiet=True, resume=True)


def test_resume_with_another_learner_fmu_of_the_same_name_is_refused(fmus, in_tmp):
    """The learner FMU is part of the run's identity, keyed by its role (it was left out, and FMUs were keyed
    by file name, so a swapped learner resumed with exit 0)."""
    import shutil
    import zipfile
    from reflearn.fmi import build as fmubuild
    learner = in_tmp / "a" / "stage.fmu"
    learner.parent.mkdir()
    shutil.copy(fmubuild.bundled_fmu("ReferenceLearner", 2), learner)
    over = ['run.out="r"', "run.iterations=2", "trajectory.duration=0.3", 'method.learner="fmu"',
            f'method.learner_fmu="{learner}"']
    root = run_scenario(scenario.load(SCEN, over), quiet=True)
    roles = json.loads((root / "checkpoint" / "run.json").read_text())["fmu_sha256"]
    assert "plant" in roles and "learner of Online-RBFNN" in roles
    with zipfile.ZipFile(learner, "a") as z:           # the same file name, other bytes
        z.writestr("documentation/note.txt", "changed")
    with pytest.raises(ScenarioError, match="an FMU changed since the run started: learner of "):
        run_scenario(scenario.load(SCEN, over), quiet=True, resume=True)


def test_resume_of_a_finished_run_changes_nothing(fmus, in_tmp):
    over = ['run.out="r"', "run.iterations=2", "trajectory.duration=0.3"]
    root = run_scenario(scenario.load(SCEN, over), quiet=True)
    before = (root / "metrics.json").read_text()
    run_scenario(scenario.load(SCEN, over), quiet=True, resume=True)
    assert json.loads((root / "metrics.json").read_text())["methods"] == json.loads(before)["methods"]


def test_resume_without_a_checkpoint_is_refused(fmus, in_tmp):
    with pytest.raises(ScenarioError, match="no checkpoint"):
        run_scenario(scenario.load(SCEN, ['run.out="empty"', "trajectory.duration=0.3"]), quiet=True, resume=True)


BROKEN = Path(__file__).parent / "broken_fmus"


@pytest.fixture(scope="module")
def faulty(tmp_path_factory):
    from reflearn.fmi.build import build_folder
    out = tmp_path_factory.mktemp("faulty")
    return {name: build_folder(BROKEN / f"{name}Stage", out, (2,))[0] for name in ("Segfault", "Hang", "Exit", "Nan")}


@pytest.mark.parametrize("name,words", [("Segfault", "killed by SIGSEGV"), ("Exit", "exit status 3"),
                                        ("Hang", "no progress"), ("Nan", "NaN or Inf")])
def test_a_plant_that_fails_in_iteration_3_ends_the_run_cleanly(faulty, in_tmp, name, words):
    path = in_tmp / "s.toml"
    path.write_text(f"""
[run]
name = "faulty"
iterations = 5
[plant]
fmu = "{faulty[name]}"
step_timeout = 2.0
parameters = {{ fault_after_runs = 2 }}
[trajectory]
duration = 0.3
[[method]]
name = "ILC"
learner = "ilc_reference"
""")
    root = run_scenario(scenario.load(path), file=path, quiet=True)      # returns: this process survived
    entry = json.loads((root / "metrics.json").read_text())["methods"]["ILC"]
    assert entry["status"] == "failed"
    assert words in entry["message"] and faulty[name].name in entry["message"]
    assert "iteration 3" in entry["message"] and "--resume" in entry["message"]
    if name != "Nan":
        assert "last good time t = 0.005" in entry["message"]
    assert len(entry["iterations"]) == 2
    for j in (1, 2):
        assert len(np.genfromtxt(root / "ILC" / f"iter_{j:03d}.csv", delimiter=",", names=True)) == 3000
    assert (root / "report.md").exists()


def test_a_reference_outside_the_declared_range_stops_and_keeps_the_best(fmus, in_tmp):
    path = in_tmp / "s.toml"
    path.write_text("[run]\nname='r'\niterations=30\n[trajectory]\nduration=0.3\n[[method]]\nname='hot'\n"
                    "learner='ilc_reference'\nlearner_options={gain=3.5, patience=100}\n")
    root = run_scenario(scenario.load(path), quiet=True)
    entry = json.loads((root / "metrics.json").read_text())["methods"]["hot"]
    assert entry["status"] == "stopped" and "outside x_r's declared range [-1000, 1000]" in entry["message"]
    its = entry["iterations"]
    assert entry["final_iteration"] == 1 + min(range(len(its)), key=lambda i: its[i]["e_rms"])


def test_the_checkpoint_log_is_appended_and_a_changed_line_is_refused(fmus, in_tmp):
    """The checkpoint's per-iteration lists are a log of one line an iteration (the last one's in the JSON until
    the method ends); a line changed after it was written makes the resume refuse the checkpoint, naming the log."""
    from reflearn.checkpoint import CheckpointError
    over = ['run.out="r"', "run.iterations=3", "trajectory.duration=0.3"]
    root = run_scenario(scenario.load(SCEN, over), quiet=True)
    log = root / "checkpoint" / "Online-RBFNN.log"
    lines = log.read_text().splitlines()
    assert len(lines) == 3 and json.loads(lines[0])["metrics"]["e_rms"] > json.loads(lines[2])["metrics"]["e_rms"]
    log.write_text("\n".join([lines[0].replace('"e_rms": ', '"e_rms": 1', 1), *lines[1:]]) + "\n")
    with pytest.raises(CheckpointError, match=r"Online-RBFNN.log: does not match the log sha256"):
        run_scenario(scenario.load(SCEN, over), quiet=True, resume=True)
