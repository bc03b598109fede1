"""`reflearn trial run --device command:... | fmu:...` (issue 29): the trial loop of docs/real-stage.md as one
command, with scripts/simulated_stage.py (the bundled FMU played by fmpy, outside reflearn) or the bundled FMU in
reflearn's process (fmu:) as the device, neither reset between trials."""
import json
import sys
from pathlib import Path

import numpy as np

from reflearn.cli import main

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = str(ROOT / "scenarios" / "trial_hybrid.toml")
SHORT = ["--set", "trajectory.duration=0.3", "--set", 'method.generator="identity"']
STAGE = f"command:{sys.executable} {ROOT / 'scripts' / 'simulated_stage.py'} {{table}} {{recording}} --seed {{trial}}"


def _simulated_stage():
    """scripts/simulated_stage.py as a module (its play() is the device's program, called in-process)."""
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import simulated_stage
    finally:
        sys.path.pop(0)
    return simulated_stage


def _e_rms(folder: Path) -> list[float]:
    entry = json.loads((folder / "metrics.json").read_text())["methods"]["Hybrid"]
    return [it["e_rms"] for it in entry["iterations"]]


def _positions(recording: Path):
    return np.genfromtxt(recording, delimiter=";", skip_header=4)[:, 2]


def _state(folder: Path) -> dict:
    return json.loads((folder / "Hybrid" / "state.json").read_text())


def test_trial_run_is_the_file_by_file_loop(fmus, in_tmp, capsys):
    """Three trials by `trial run` give the e_rms of three trials played and updated by hand, exactly, on a stage
    never reset (simulated_stage.py keeps it in the recordings' folder by default); a second `trial run`
    continues where the first stopped, the stage as well."""
    assert main(["trial", "run", SCENARIO, "--out", "auto", "--device", STAGE, "--trials", "2", *SHORT]) == 0
    assert main(["trial", "run", SCENARIO, "--out", "auto", "--device", STAGE, "--trials", "1", *SHORT]) == 0
    assert "auto: continuing (Hybrid: 2 trials, learning)" in capsys.readouterr().out
    assert main(["trial", "start", SCENARIO, "--out", "hand", *SHORT]) == 0
    simulated_stage = _simulated_stage()
    for k in (1, 2, 3):
        simulated_stage.play(in_tmp / "hand" / "Hybrid" / f"reference_{k:03d}.txt", k, in_tmp / f"rec_{k}.csv",
                             state=in_tmp / "hand_stage.npz")
        assert main(["trial", "update", "hand", str(in_tmp / f"rec_{k}.csv")]) == 0
    auto = _e_rms(in_tmp / "auto")
    assert len(auto) == 3 and auto == _e_rms(in_tmp / "hand") and auto[2] < auto[0] / 3
    assert sorted(p.name for p in (in_tmp / "auto" / "device").iterdir()) == [
        f"Hybrid_trial_00{k}.csv" for k in (1, 2, 3)] + ["simulated_stage.npz"]
    for k in (2, 3):     # the same trials from rest are other experiments
        simulated_stage.play(in_tmp / "hand" / "Hybrid" / f"reference_{k:03d}.txt", k, in_tmp / f"rest_{k}.csv")
        diff = _positions(in_tmp / f"rest_{k}.csv") - _positions(in_tmp / f"rec_{k}.csv")
        assert np.max(np.abs(diff)) * 1e6 > 0.1       # um, 50x the sensor noise: the stage carried over


def test_a_failing_device_changes_nothing_and_a_kept_recording_is_not_played_again(fmus, in_tmp, capsys):
    assert main(["trial", "run", SCENARIO, "--out", "t", "--device", STAGE, "--trials", "1", *SHORT]) == 0
    before = _state(in_tmp / "t")
    capsys.readouterr()
    assert main(["trial", "run", SCENARIO, "--out", "t", "--device", "command:false {recording}", *SHORT]) == 1
    err = capsys.readouterr().err
    assert "ended with exit status 1 in trial 2; nothing was learnt from it" in err and err.count("error") == 1
    assert _state(in_tmp / "t") == before and not list((in_tmp / "t" / "device").glob("*trial_002*"))
    # killed after the device recorded trial 2, before its update committed: the next run learns from it
    # without playing it (the device given here would fail if it were called)
    simulated_stage = _simulated_stage()
    simulated_stage.play(in_tmp / "t" / "Hybrid" / "reference_002.txt", 2,
                         in_tmp / "t" / "device" / "Hybrid_trial_002.csv")
    assert main(["trial", "run", SCENARIO, "--out", "t", "--device", "command:false {recording}", "--trials", "1",
                 *SHORT]) == 0
    assert "trial 2: recorded before the last stop" in capsys.readouterr().out
    assert _state(in_tmp / "t")["trials_done"] == 2


def test_a_refused_recording_is_set_aside_and_the_trial_played_again(fmus, in_tmp, capsys):
    assert main(["trial", "run", SCENARIO, "--out", "t", "--trials", "1", *SHORT,
                 "--device", "command:sh -c 'echo not a recording > {recording}'"]) == 1
    assert "Hybrid_trial_001.csv" in capsys.readouterr().err
    device = in_tmp / "t" / "device"
    assert [p.name for p in device.iterdir()] == ["Hybrid_trial_001.refused.csv"]
    assert _state(in_tmp / "t")["trials_done"] == 0
    assert main(["trial", "run", SCENARIO, "--out", "t", "--trials", "1", "--device", STAGE, *SHORT]) == 0
    assert _state(in_tmp / "t")["trials_done"] == 1 and (device / "Hybrid_trial_001.csv").exists()


def test_bad_device_specs_and_another_scenario_are_refused_in_one_line(fmus, in_tmp, capsys):
    for i, (spec, words) in enumerate((("ssh:stage", "expected command:PROGRAM"),
                                       ("command:prog {table}", "no {recording}"),
                                       ("command:prog {recording} {tabel}", "placeholder 'tabel' is not one of"),
                                       ("command:/no/such/program {recording}", "'/no/such/program' not found"))):
        assert main(["trial", "run", SCENARIO, "--out", f"t{i}", "--device", spec, "--trials", "1", *SHORT]) == 1, spec
        assert words in capsys.readouterr().err, spec
    assert main(["trial", "run", SCENARIO, "--out", "s", "--device", STAGE, "--recording-suffix", "csv/../x"]) == 2
    assert "--recording-suffix 'csv/../x': expected a file suffix" in capsys.readouterr().err
    assert main(["trial", "run", SCENARIO, "--out", "s", "--device", STAGE, "--trials", "1", *SHORT]) == 0
    assert main(["trial", "run", SCENARIO, "--out", "s", "--device", STAGE, "--set", "trajectory.duration=0.4"]) == 1
    assert "started from another scenario" in capsys.readouterr().err


def test_a_trial_scenario_with_a_plant_is_refused_naming_it(in_tmp, capsys):
    """[plant] in a [trial] scenario was accepted and its FMU, step_timeout and limits silently ignored."""
    path = in_tmp / "t.toml"
    path.write_text(Path(SCENARIO).read_text() + '\n[plant]\nfmu = "bundled:PiezoStage"\nstep_timeout = 1.0\n')
    assert main(["trial", "start", str(path), "--out", "t", *SHORT]) == 1
    err = capsys.readouterr().err
    assert "t.toml: plant: a trial scenario drives a real stage" in err and not (in_tmp / "t").exists()


def test_an_fmu_device_keeps_the_stage_between_trials_and_between_trial_runs(fmus, in_tmp, capsys):
    """--device fmu:bundled:PiezoStage: the stage is never reset. Two `trial run`s (2 trials, then 1: the second
    continues the stage from device/stage.npz) give exactly the e_rms of one `trial run` of 3 trials; trial 1 is
    the command device's played with --reset (both from rest, the same noise seed), later trials are not
    (the stage carried over)."""
    dev = ["--device", "fmu:bundled:PiezoStage"]
    assert main(["trial", "run", SCENARIO, "--out", "split", *dev, "--trials", "2", *SHORT]) == 0
    assert (in_tmp / "split" / "device" / "stage.npz").is_file()
    assert main(["trial", "run", SCENARIO, "--out", "split", *dev, "--trials", "1", *SHORT]) == 0
    assert main(["trial", "run", SCENARIO, "--out", "whole", *dev, "--trials", "3", *SHORT]) == 0
    assert main(["trial", "run", SCENARIO, "--out", "reset", "--device", STAGE + " --reset", "--trials", "2",
                 *SHORT]) == 0
    split, whole, reset = _e_rms(in_tmp / "split"), _e_rms(in_tmp / "whole"), _e_rms(in_tmp / "reset")
    assert len(split) == 3 and split == whole and split[2] < split[0] / 3
    assert abs(split[0] / reset[0] - 1) < 1e-6 and abs(split[1] / reset[1] - 1) > 1e-3, (split, reset)
    capsys.readouterr()
    assert main(["trial", "run", SCENARIO, "--out", "bad", "--device", "fmu:", *SHORT]) == 1
    assert "expected fmu:FMU" in capsys.readouterr().err


def test_a_dry_run_prints_the_command_of_the_next_trial_and_writes_nothing(fmus, in_tmp, capsys):
    assert main(["trial", "run", SCENARIO, "--out", "dry", "--device", STAGE, "--dry-run", *SHORT]) == 0
    out = capsys.readouterr().out
    assert not (in_tmp / "dry").exists()
    line = out.splitlines()[-1].strip()
    assert line.startswith(sys.executable) and "simulated_stage.py" in line and "reference_001.txt" in line
    assert "'<recording of trial 1>' --seed 1" in line
    assert main(["trial", "run", SCENARIO, "--out", "dry", "--device", "fmu:bundled:PiezoStage", "--dry-run",
                 *SHORT]) == 0
    assert "time(s) on bundled:PiezoStage, never reset" in capsys.readouterr().out
