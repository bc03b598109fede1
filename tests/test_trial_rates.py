"""Recordings at a rate that is not a whole multiple or fraction of the table's: a controller's recorder and wave
generator have independent rate dividers, and the recorder's trigger falls between its samples. A 10 kHz table
played on the simulated stage, recorded at 5, 6.67, 7, 12.5 and 20 kHz with the recorder starting 0.13 ms after
the wave generator: each is aligned to the offset it was made with and learnt as the 10 kHz recording is."""
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from reflearn.cli import main

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from simulated_stage import TS, play  # noqa: E402  (the worked example's stage, docs/real-stage.md)

SCENARIO = str(ROOT / "scenarios" / "trial_hybrid.toml")
SHORT = ["--set", "trajectory.duration=0.3", "--set", 'method.generator="identity"']
OFFSET = 1.3e-4         # [s] the recorder starts 1.3 table samples after the wave generator


def _recorded_at(rate: float, table: np.ndarray, stage: dict, out: Path) -> Path:
    """What a recorder at `rate` [Hz] started OFFSET late would hold: the held table (the set point the
    controller saw) and the stage's position and voltage (10 kHz, interpolated) at its sampling instants."""
    t = np.arange(int((len(table) - 1) * TS / (1 / rate) * 0.999)) / rate
    t = t[t + OFFSET <= (len(table) - 1) * TS]
    at = t + OFFSET
    held = table[np.minimum(np.floor(at / TS + 1e-9).astype(int), len(table) - 1)]
    grid = np.arange(len(stage["pos"])) * TS
    rows = zip(t, held * 1e-6, np.interp(at, grid, stage["pos"]), np.interp(at, grid, stage["volt"]))
    out.write_text("t,target,pos,volt\n" + "".join(f"{a:.9f},{b:.12e},{c:.12e},{d:.9g}\n" for a, b, c, d in rows))
    return out


def _trial(folder: Path) -> dict:
    entry = json.loads((folder / "metrics.json").read_text())["methods"]["Hybrid"]
    return {"e_rms": entry["iterations"][0]["e_rms"], "offset": entry["trials"][0]["offset_s"]}


@pytest.mark.parametrize("rate", [5000.0, 20000.0 / 3, 7000.0, 12500.0, 20000.0])
def test_a_recording_at_any_rate_is_aligned_and_learnt_as_the_tables_rate(fmus, in_tmp, rate):
    assert main(["trial", "start", SCENARIO, "--out", "base", *SHORT]) == 0
    shutil.copytree(in_tmp / "base", in_tmp / "other")
    table_file = in_tmp / "base" / "Hybrid" / "reference_001.txt"
    play(table_file, 1, in_tmp / "stage.csv", late=0, ratio=1)          # the stage at the table's own rate
    raw = np.genfromtxt(in_tmp / "stage.csv", delimiter=";", names=True, skip_header=3)
    stage = {"pos": np.asarray(raw["pos"]), "volt": np.asarray(raw["volt"])}
    same = _recorded_at(1 / TS, np.loadtxt(table_file), stage, in_tmp / "rec_10k.csv")
    other = _recorded_at(rate, np.loadtxt(table_file), stage, in_tmp / "rec_other.csv")
    assert main(["trial", "update", "base", str(same)]) == 0
    assert main(["trial", "update", "other", str(other)]) == 0
    base, got = _trial(in_tmp / "base"), _trial(in_tmp / "other")
    assert abs(got["offset"] - OFFSET) < 0.5 * TS, got          # to a fraction of a table sample
    assert got["e_rms"] == pytest.approx(base["e_rms"], rel=0.05)
