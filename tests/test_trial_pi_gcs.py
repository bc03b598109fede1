"""`reflearn trial run --device pi-gcs:HOST:PORT` (trial/pi_gcs.py): PI's own client, pipython, over TCP against
scripts/gcs_simulator.py (the bundled PiezoStage behind the subset of GCS 2.0 the adapter sends, refusing what a
controller refuses), as a user with a PI controller runs it; each refusal one line, the trial folder unchanged."""
import json
import sys
from pathlib import Path

import pytest

from reflearn.cli import main
from reflearn.trial.state import folder_digest

pytest.importorskip("pipython")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from gcs_simulator import GcsSimulator  # noqa: E402  (the simulated controller, docs/real-stage.md)

SCENARIO = str(ROOT / "scenarios" / "trial_pi.toml")
SHORT = ["--set", "trajectory.duration=0.3", "--set", 'method.generator="identity"']


def _e_rms(folder: Path) -> list[float]:
    return [it["e_rms"] for it in json.loads((folder / "metrics.json").read_text())["methods"]["Hybrid"]["iterations"]]


def _run(out: str, device: str, trials: int = 1, *extra) -> int:
    return main(["trial", "run", SCENARIO, "--out", out, "--device", device, "--trials", str(trials), *SHORT, *extra])


def test_trials_on_the_gcs_simulator_are_those_of_the_stage_in_process(fmus, in_tmp, capsys):
    """Three trials through pipython and the simulated controller give the fmu: device's e_rms within 1 %
    (the same stage, never reset; the controller also moves it to the table's first value around each trial)."""
    sim = GcsSimulator().start()
    try:
        assert _run("gcs", f"pi-gcs:127.0.0.1:{sim.port}", 3) == 0
    finally:
        sim.stop()
    assert _run("fmu", "fmu:bundled:PiezoStage", 3) == 0
    gcs, fmu = _e_rms(in_tmp / "gcs"), _e_rms(in_tmp / "fmu")
    assert len(gcs) == 3 and gcs[2] < gcs[0] / 3
    assert all(abs(a / b - 1) < 0.01 for a, b in zip(gcs, fmu)), (gcs, fmu)
    assert sim.controller.target == pytest.approx(float((in_tmp / "gcs" / "Hybrid" / "reference_003.txt")
                                                        .read_text().split()[0]))     # left at the first value


@pytest.mark.parametrize("controller, message", [
    ({"servo": False}, "the servo of axis 1 is off before trial 1"),
    ({"max_points": 1000}, "WAV in trial 1: GCS error 67"),
    ({"drop_after": 30}, "in trial 1: no answer within"),
    ({"trip_at_play": 1}, "the servo of axis 1 is off after trial 1 (the stage tripped it"),
    ({"overflow_at_play": 1}, "axis 1's control output is in overflow after trial 1")])
def test_what_the_controller_refuses_is_one_line_and_the_trial_is_played_again(fmus, in_tmp, capsys, controller,
                                                                                 message):
    assert main(["trial", "start", SCENARIO, "--out", "t", *SHORT]) == 0
    before = folder_digest(in_tmp / "t")
    sim = GcsSimulator(**controller).start()
    try:
        assert _run("t", f"pi-gcs:127.0.0.1:{sim.port}") == 1
    finally:
        sim.stop()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and "nothing was learnt" in err[0], err
    after = folder_digest(in_tmp / "t")
    assert {k: v for k, v in after.items() if not k.startswith("device")} == before
    sim = GcsSimulator().start()           # the controller put right: the same trial is played and learnt
    try:
        assert _run("t", f"pi-gcs:127.0.0.1:{sim.port}") == 0
    finally:
        sim.stop()
    assert len(_e_rms(in_tmp / "t")) == 1


def test_a_stroke_outside_the_controllers_travel_or_no_controller_is_refused_before_a_trial(fmus, in_tmp, capsys):
    sim = GcsSimulator().start()
    try:
        assert _run("t", f"pi-gcs:127.0.0.1:{sim.port}", 1, "--set", "trial.limits.stroke=[-20.0, 70.0]") == 1
    finally:
        sim.stop()
    assert "reaches outside axis 1's travel range -10 to 110 um (TMN?, TMX?)" in capsys.readouterr().err
    assert _run("u", f"pi-gcs:127.0.0.1:{sim.port}") == 1            # the server is gone
    assert "cannot connect" in capsys.readouterr().err
    assert main(["trial", "run", SCENARIO, "--out", "v", "--device", "pi-gcs:", *SHORT]) == 1
    assert "expected pi-gcs:HOST or pi-gcs:HOST:PORT" in capsys.readouterr().err


def test_a_dry_run_prints_the_next_trials_commands_and_sends_none_that_change_the_stage(fmus, in_tmp, capsys):
    sim = GcsSimulator().start()
    try:
        assert _run("t", f"pi-gcs:127.0.0.1:{sim.port}", 1, "--dry-run") == 0
        out = capsys.readouterr().out
        assert not (in_tmp / "t").exists()                       # nothing started, nothing written
        assert sim.controller.tables == {} and sim.controller.stage.elapsed is None      # nothing sent, nothing moved
        lines = [line.strip() for line in out.splitlines()]
        assert lines[0].startswith("Hybrid trial 1, dry run") and "WCL 1" in lines
        assert lines.index("WCL 1") < lines.index("WSL 1 1") < lines.index("WGO 1 1") < lines.index("DRR? 1 3100 1 2")
        assert sum(line.startswith("WAV 1 ") for line in lines) == 31           # 3100 points in bunches of 100
        assert _run("t", f"pi-gcs:127.0.0.1:{sim.port}", 1) == 0      # then a trial, and the dry run of the next
        assert _run("t", f"pi-gcs:127.0.0.1:{sim.port}", 1, "--dry-run") == 0
        assert "Hybrid trial 2, dry run" in capsys.readouterr().out
        assert len(_e_rms(in_tmp / "t")) == 1
    finally:
        sim.stop()


def _killed_run(sim, out: Path, when: str) -> None:
    """`trial run` of 3 trials in a child process, SIGKILLed in trial 2: while the controller receives its table
    ("upload"), while the stage plays it ("play"), or once its recording is written ("update")."""
    import os
    import signal
    import subprocess
    import threading
    import time
    args = [sys.executable, "-m", "reflearn.cli", "trial", "run", SCENARIO, "--out", str(out), "--device",
            f"pi-gcs:127.0.0.1:{sim.port}", "--trials", "3", *SHORT]
    child = subprocess.Popen(args, env={**os.environ, "PYTHONPATH": str(ROOT / "python")},
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    def hook(line, ctl):
        if ctl.plays == 1 and ((when == "upload" and line.startswith("WAV 1 &")) or
                               (when == "play" and line.startswith("WGO 1 1"))):
            threading.Timer(0.3 if when == "play" else 0.0, child.kill).start()
    sim.hook = hook
    if when == "update":
        recording = out / "device" / "Hybrid_trial_002.csv"
        deadline = time.time() + 120
        while not recording.exists() and time.time() < deadline:
            time.sleep(0.001)
        os.kill(child.pid, signal.SIGKILL)
    child.wait(timeout=120)
    sim.hook = None
    assert child.returncode == -signal.SIGKILL, child.stderr.read()


@pytest.mark.parametrize("when", ["upload", "play", "update"])
def test_a_killed_trial_run_goes_on_where_it_stopped(fmus, in_tmp, capsys, when):
    """kill -9 during trial 2's upload, play or update, then `trial run` again: three trials learnt, each from one
    recording; the stage played trial 2 once when the kill came before its play (upload) or after its recording
    (update: learnt from the kept recording, the final table the uninterrupted run's), twice when the kill came
    while it played (there was no recording to learn from)."""
    whole = GcsSimulator().start()
    try:
        assert _run("whole", f"pi-gcs:127.0.0.1:{whole.port}", 3) == 0
    finally:
        whole.stop()
    sim = GcsSimulator(play_seconds=1.0 if when == "play" else 0.0).start()
    try:
        _killed_run(sim, in_tmp / "killed", when)
        done = json.loads((in_tmp / "killed" / "Hybrid" / "state.json").read_text())["trials_done"]
        assert done in (1, 2)               # trial 2 committed (or not) when the update was killed
        assert _run("killed", f"pi-gcs:127.0.0.1:{sim.port}", 3 - done) == 0
    finally:
        sim.stop()
    trials = json.loads((in_tmp / "killed" / "metrics.json").read_text())["methods"]["Hybrid"]["trials"]
    assert [t["trial"] for t in trials] == [1, 2, 3] and len({t["sha256"] for t in trials}) == 3
    assert sim.controller.plays == (4 if when == "play" else 3)
    final = (in_tmp / "killed" / "Hybrid" / "reference_004.txt").read_text()
    if when != "play":
        assert final == (in_tmp / "whole" / "Hybrid" / "reference_004.txt").read_text()
    else:
        assert all(abs(a / b - 1) < 0.01 for a, b in zip(_e_rms(in_tmp / "killed"), _e_rms(in_tmp / "whole")))
