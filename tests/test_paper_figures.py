"""The shipped paper scenarios, run in full, against the figures the issues ask for.

These are the numbers docs/results.md quotes; each test runs `reflearn run` on the shipped file.
"""
import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("paper")


def run(workdir, name, *sets):
    out = name + "_" + hashlib.sha256(repr(sets).encode()).hexdigest()[:8]
    args = [sys.executable, "-m", "reflearn.cli", "run", str(REPO / "scenarios" / f"{name}.toml"), "--quiet",
            "--out", out]
    for s in sets:
        args += ["--set", s]
    proc = subprocess.run(args, cwd=workdir, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads((workdir / out / "metrics.json").read_text())


def final(m, method):
    e = m["methods"][method]
    return e["iterations"][e["final_iteration"] - 1]


def test_table3_offline_dnn(fmus, workdir):
    m = run(workdir, "offline_table3")
    pid, dnn, ladrc = final(m, "PID"), final(m, "Offline-DNN"), final(m, "LADRC")
    assert dnn["e_rms"] <= 0.2 * pid["e_rms"] and dnn["e_max"] <= 0.2 * pid["e_max"]
    assert dnn["e_rms"] < ladrc["e_rms"]


def test_forward_dnn_helps_but_less_than_offline_dnn(fmus, workdir):
    m = run(workdir, "offline_table3")
    assert final(m, "Offline-DNN")["e_rms"] < final(m, "Forward-DNN")["e_rms"] < final(m, "PID")["e_rms"]


@pytest.mark.parametrize("sets", [
    ("trajectory.seed=2024", "trajectory.max_speed=700.0", "trajectory.high=40.0"),   # slower, smaller range
    ("plant.parameters.k=1.1", "plant.parameters.m=6.966e-09"),                      # stiffness and mass +10 %
])
def test_offline_dnn_generalises(fmus, workdir, sets):
    methods = run(workdir, "offline_table3")["methods"]
    nominal, forward = methods["Offline-DNN"]["model"], methods["Forward-DNN"]["model"]
    m = run(workdir, "offline_table3", *sets, f'method[2].model="{nominal}"', "method[2].reuse_model=true",
            f'method[3].model="{forward}"', "method[3].reuse_model=true")
    assert m["methods"]["Offline-DNN"]["model"] == nominal
    for key in ("e_rms", "e_max"):
        assert final(m, "Offline-DNN")[key] <= 0.4 * final(m, "PID")[key]


def test_table4_hybrid_vs_ilc(fmus, workdir):
    m = run(workdir, "hybrid_vs_ilc_table4")
    pid = final(m, "PID")
    hybrid = m["methods"]["Hybrid"]["iterations"]
    assert len(hybrid) == 10
    assert hybrid[9]["e_rms"] <= 0.01 * pid["e_rms"]
    assert hybrid[9]["e_max"] <= 0.012 * pid["e_max"]
    floor = m["noise_floor_rms"]
    assert hybrid[9]["e_rms"] <= 1.5 * floor

    def first_within(name, factor=2.0):
        its = m["methods"][name]["iterations"]
        return next((j + 1 for j, it in enumerate(its) if it["e_rms"] <= factor * floor), 99)

    assert first_within("Hybrid") < first_within("Online-RBFNN")
    assert first_within("Hybrid") < first_within("ILC (u_ff, P-type 0.8)")
    assert hybrid[9]["e_rms"] < final(m, "ILC (u_ff, P-type 0.8)")["e_rms"]
    assert hybrid[9]["e_rms"] < final(m, "ILC (x_r, P-type 0.8)")["e_rms"]
