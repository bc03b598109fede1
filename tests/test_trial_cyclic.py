"""Cyclic trials ([trial] cycles, settle_cycles): the wave generator plays a periodic task's table back to back,
the recorder captures every cycle, and the learner learns from the mean of the cycles after the settling ones,
with the bundled PiezoStage as the stage (in this process, never reset, and scripts/simulated_stage.py)."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from reflearn.cli import main

ROOT = Path(__file__).resolve().parents[1]
STAGE = (f"command:{sys.executable} {ROOT / 'scripts' / 'simulated_stage.py'} {{table}} {{recording}} "
         "--seed {trial} --cycles {cycles}")
FMU = "fmu:bundled:PiezoStage"
SCENARIO = """
[run]
name = "cyclic"
iterations = 5
[trial]
sample_time = 1e-4
table_resolution = 1e-5
cycles = {cycles}
settle_cycles = {settle}
[trial.recording]
time = {{ name = "t", unit = "s" }}
x = {{ name = "pos", unit = "m" }}
x_r = {{ name = "target", unit = "m" }}
[trial.limits]
stroke = [-1.0, 70.0]
max_rate = 50000.0
[trajectory]
kind = "triangle"
{trajectory}
[[method]]
name = "ILC"
learner = "ilc_reference"
"""


TRIANGLE = 'wave = { frequency = 100.0, amplitude = 10.0, periods = 5, offset = 12.0, steady = true }'
RAMP = 'kind = "csv"\nfile = "ramp.csv"'          # 0 to 10 um: ends elsewhere than it starts


def _scenario(folder: Path, cycles=4, settle=1, trajectory=TRIANGLE, name="cyclic") -> str:
    path = folder / f"{name}_{cycles}_{settle}.toml"
    text = SCENARIO.format(cycles=cycles, settle=settle, trajectory=trajectory)
    if trajectory == RAMP:
        text = text.replace('kind = "triangle"\n', "")
        (folder / "ramp.csv").write_text("time,x_d\n" + "".join(f"{k * 1e-3:g},{k * 0.2:g}\n" for k in range(51)))
    path.write_text(text)
    return str(path)


def _trials(folder: Path) -> list[dict]:
    return json.loads((folder / "metrics.json").read_text())["methods"]["ILC"]["trials"]


def _e_rms(folder: Path) -> list[float]:
    return [it["e_rms"] for it in json.loads((folder / "metrics.json").read_text())["methods"]["ILC"]["iterations"]]


def test_a_cyclic_trial_learns_from_the_mean_of_its_cycles(fmus, in_tmp, capsys):
    assert main(["trial", "run", _scenario(in_tmp), "--out", "t", "--device", FMU, "--trials", "3"]) == 0
    out = capsys.readouterr().out
    assert "5 times back to back, the recorder capturing all 5 (1 settling, 4 averaged)" in out
    n = len(np.loadtxt(in_tmp / "t" / "ILC" / "reference_001.txt"))
    assert n == 500                                              # one cycle: 5 periods of 100 Hz at 10 kHz, no leads
    rec = np.genfromtxt(in_tmp / "t" / "device" / "ILC_trial_001.csv", delimiter=",", names=True)
    assert len(rec) == 5 * n
    cycles = rec["pos"].reshape(5, n) * 1e6
    x = np.genfromtxt(in_tmp / "t" / "ILC" / "iter_001.csv", delimiter=",", names=True)["x"]
    assert np.max(np.abs(x - cycles[1:].mean(axis=0))) < 1e-6      # the mean of the four after the settling one
    info = [t["cycles"] for t in _trials(in_tmp / "t")]
    assert [i["played"] for i in info] == [5, 5, 5] and all(i["averaged"] == 4 and i["settle"] == 1 for i in info)
    x_d = np.load(in_tmp / "t" / "trajectory.npz")["x_d"]
    per_cycle = [float(np.sqrt(np.mean((c - x_d) ** 2))) for c in cycles]
    assert np.allclose(info[0]["e_rms_per_cycle"], per_cycle, rtol=1e-6)
    e = _e_rms(in_tmp / "t")
    assert e[2] < 0.6 * e[0]
    assert "then 4 averaged" in (in_tmp / "t" / "report.md").read_text()


def test_the_noise_left_in_the_mean_falls_as_the_square_root_of_the_cycles(fmus, in_tmp):
    """One trial of the same table, averaged over 2, 8 and 32 cycles: the noise left in the mean (the cycles'
    spread over sqrt(cycles)) halves with every fourfold count, from the stage's 2 nm sensor noise."""
    noise = {}
    for k in (2, 8, 32):
        assert main(["trial", "run", _scenario(in_tmp, k, 1), "--out", f"k{k}", "--device", FMU, "--trials", "1"]) == 0
        noise[k] = _trials(in_tmp / f"k{k}")[0]["cycles"]["noise_in_mean_um"]
    assert 1.7 < noise[2] / noise[8] < 2.3 and 1.7 < noise[8] / noise[32] < 2.3, noise
    assert noise[2] * np.sqrt(2) == pytest.approx(0.002, rel=0.25)


def test_the_command_device_is_told_the_cycles_and_a_late_recorder_misses_only_a_settling_cycle(fmus, in_tmp):
    """scripts/simulated_stage.py --cycles {cycles}: its recorder starts 1.85 ms after the wave generator, so the
    settling cycle is not whole (no e_rms); the averaged cycles are, and give the in-process stage's mean."""
    scenario = _scenario(in_tmp)
    assert main(["trial", "run", scenario, "--out", "cmd", "--device", STAGE, "--trials", "1"]) == 0
    assert main(["trial", "run", scenario, "--out", "fmu", "--device", FMU, "--trials", "1"]) == 0
    cycles = _trials(in_tmp / "cmd")[0]["cycles"]
    assert cycles["e_rms_per_cycle"][0] is None and None not in cycles["e_rms_per_cycle"][1:]
    assert _e_rms(in_tmp / "cmd")[0] == pytest.approx(_e_rms(in_tmp / "fmu")[0], rel=1e-6)


def test_what_a_cyclic_trial_cannot_play_is_refused_naming_it(fmus, in_tmp, capsys):
    assert main(["trial", "start", _scenario(in_tmp, trajectory=RAMP, name="ramp"), "--out", "a"]) == 1
    err = capsys.readouterr().err
    assert "trial.cycles" in err and "would jump between cycles" in err and "steady = true" in err
    assert not (in_tmp / "a").exists()
    lead = Path(_scenario(in_tmp, name="lead"))
    lead.write_text(lead.read_text().replace("settle_cycles = 1\n", "settle_cycles = 1\nlead_in = 0.005\n"))
    assert main(["trial", "start", str(lead), "--out", "b"]) == 1
    assert "trial.lead_in" in capsys.readouterr().err
    no_cycles = STAGE.replace(" --cycles {cycles}", "")
    assert main(["trial", "run", _scenario(in_tmp), "--out", "c", "--device", no_cycles, "--trials", "1"]) == 1
    assert "no {cycles}" in capsys.readouterr().err
