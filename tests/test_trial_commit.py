"""A trial is committed as one step (trial/state.py): a kill -9 before any of the files `trial update` writes, or a
full disk at any of them, leaves the folder at the previous trial or the next once the next command (here `trial
status`) has settled it: the same files as an uninterrupted folder at that trial, a report and metrics.json that
match state.json, no temporary file; and the update played again gives the uninterrupted folder's e_rms."""
import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from reflearn.cli import main

ROOT = Path(__file__).resolve().parents[1]
# the update in a child process whose Nth os.replace (every file the package writes ends in one: results.
# atomic_output) is a kill -9 of itself (KILL_AT=N), or that counts them (KILL_AT=0, printed at exit)
CHILD = """
import atexit, os, sys
at, count = int(os.environ["KILL_AT"]), [0]
real = os.replace
def replace(a, b):
    count[0] += 1
    if count[0] == at:
        os.kill(os.getpid(), 9)
    return real(a, b)
os.replace = replace
if not at:
    atexit.register(lambda: print("replaces", count[0]))
from reflearn.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _files(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file() and p.name != "trial.json"}


def _e_rms(folder: Path) -> list[float]:
    return [it["e_rms"] for it in json.loads((folder / "metrics.json").read_text())["methods"]["Hybrid"]["iterations"]]


def _done(folder: Path) -> int:
    return json.loads((folder / "Hybrid" / "state.json").read_text())["trials_done"]


@pytest.fixture(scope="module")
def trials(hybrid_trial):
    """A folder after trial 1 ("one"), the recording of trial 2, and the same folder after trial 2 ("two")."""
    root = hybrid_trial
    if not (root / "two").exists():
        shutil.copytree(root / "one", root / "two")
        assert main(["trial", "update", str(root / "two"), str(root / "rec_2.csv")]) == 0
    return root


def _child(folder: Path, recording: Path, at: int) -> subprocess.CompletedProcess:
    env = {**os.environ, "KILL_AT": str(at), "PYTHONPATH": str(ROOT / "python")}
    return subprocess.run([sys.executable, "-c", CHILD, "trial", "update", str(folder), str(recording)],
                          env=env, capture_output=True, text=True, timeout=120)


def _check_settled(folder: Path, trials: Path) -> int:
    """The folder, settled by `trial status`, is the uninterrupted one at trial 1 or 2; returns which."""
    assert main(["trial", "status", str(folder)]) == 0
    k = _done(folder)
    assert k in (1, 2)
    twin = trials / ("one" if k == 1 else "two")
    assert _files(folder) == _files(twin)
    assert _e_rms(folder) == _e_rms(twin)
    assert not list(folder.rglob(".*.tmp"))
    report = (folder / "report.md").read_text()
    assert f"| Hybrid | {k} |" in report and f"| Hybrid | {k + 1} |" not in report
    return k


def test_a_kill_before_any_write_of_an_update_leaves_the_previous_or_the_next_trial(trials, tmp_path, capsys):
    counted = _child(_copy(trials, tmp_path, "count"), trials / "rec_2.csv", 0)
    assert counted.returncode == 0, counted.stderr
    writes = int(counted.stdout.split("replaces")[-1])
    assert writes >= 12                           # iteration, three tables, arrays, state, metrics, report, plots...
    seen = set()
    for at in range(1, writes + 1):
        folder = _copy(trials, tmp_path, f"kill_{at}")
        done = _child(folder, trials / "rec_2.csv", at)
        assert done.returncode == -9, (at, done.stdout, done.stderr)
        k = _check_settled(folder, trials)
        seen.add(k)
        if k == 1:                                # not committed: the same update again learns the same
            assert main(["trial", "update", str(folder), str(trials / "rec_2.csv")]) == 0
            assert _e_rms(folder) == _e_rms(trials / "two")
    assert seen == {1, 2}                         # kills before and after the commit
    capsys.readouterr()


def test_a_full_disk_at_any_write_of_an_update_leaves_the_previous_or_the_next_trial(trials, tmp_path, monkeypatch,
                                                                                         capsys):
    real, count = os.replace, [0]
    counting = lambda a, b: (count.__setitem__(0, count[0] + 1), real(a, b))[1]  # noqa: E731
    monkeypatch.setattr(os, "replace", counting)
    assert main(["trial", "update", str(_copy(trials, tmp_path, "count")), str(trials / "rec_2.csv")]) == 0
    writes, outcomes = count[0], {}
    for at in range(1, writes + 1):
        folder, count[0] = _copy(trials, tmp_path, f"full_{at}"), 0

        def full(a, b, at=at):
            count[0] += 1
            if count[0] == at:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(b))
            return real(a, b)
        monkeypatch.setattr(os, "replace", full)
        status = main(["trial", "update", str(folder), str(trials / "rec_2.csv")])
        monkeypatch.setattr(os, "replace", real)
        err = capsys.readouterr().err
        k = _check_settled(folder, trials)
        assert (status, k) in ((1, 1), (0, 2)), (at, status, k, err)     # failed and rolled back, or committed
        if status:
            assert err.count("\n") == 1 and "No space left on device" in err
        elif at <= writes - 1:                    # a write after the commit failed: said, not an error
            assert "is learnt and committed" in err or err == ""
        outcomes[at] = k
    assert set(outcomes.values()) == {1, 2}


def _copy(trials: Path, tmp_path: Path, name: str) -> Path:
    folder = tmp_path / name
    shutil.copytree(trials / "one", folder)
    return folder
