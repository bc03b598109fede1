"""What an --out may write over (reflearn.outputs, issue 31): `run --out` over another run, a trial folder or a
folder of other files, `export --out` over a special file, a link and a run's own records are refused in one
line, and what was there is byte-identical afterwards; --force replaces what it is meant to."""
import hashlib
import os
from pathlib import Path

import pytest

from reflearn.cli import main
from test_trial import ONLINE, TRIAL_SCENARIO, sets

QUICK = """
[run]
name = "{name}"
iterations = 1
[plant]
fmu = "bundled:PiezoStage"
[trajectory]
duration = 0.3
[[method]]
name = "PID"
"""


def scenario_file(tmp_path: Path, name: str) -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(QUICK.format(name=name))
    return path


def digest(folder: Path) -> dict:
    """Every file under `folder` (links not followed) by its relative path: the sha256 of its bytes."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and not p.is_symlink()}


@pytest.fixture(scope="module")
def a_run(fmus, tmp_path_factory):
    work = tmp_path_factory.mktemp("outputs")
    assert main(["run", str(scenario_file(work, "first")), "--out", str(work / "first"), "--quiet"]) == 0
    return work, work / "first"


def test_run_over_another_run_is_refused_and_force_replaces_it(a_run, tmp_path, capsys):
    work, first = a_run
    target = tmp_path / "other"
    assert main(["run", str(scenario_file(tmp_path, "other")), "--out", str(target), "--quiet"]) == 0
    before = digest(target)
    capsys.readouterr()
    assert main(["run", str(scenario_file(tmp_path, "second")), "--out", str(target), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert f"{target}: holds the run 'other', not 'second'" in err and "--force" in err and "Traceback" not in err
    assert digest(target) == before
    assert main(["run", str(scenario_file(tmp_path, "other")), "--out", str(target), "--quiet"]) == 0   # its own
    assert main(["run", str(scenario_file(tmp_path, "second")), "--out", str(target), "--quiet", "--force"]) == 0
    assert '"second"' in (target / "scenario.json").read_text()


def test_run_over_a_trial_folder_is_refused_even_with_force(fmus, tmp_path, capsys):
    trial = tmp_path / "trials"
    assert main(["trial", "start", str(TRIAL_SCENARIO), "--out", str(trial)] + sets(ONLINE)) == 0
    before = digest(trial)
    capsys.readouterr()
    for extra in ([], ["--force"]):
        assert main(["run", str(scenario_file(tmp_path, "x")), "--out", str(trial), "--quiet", *extra]) == 1
        assert "is a trial folder" in capsys.readouterr().err
    assert digest(trial) == before


def test_run_into_a_folder_of_other_files_or_a_link_is_refused(fmus, tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("keep me")
    path = scenario_file(tmp_path, "x")
    assert main(["run", str(path), "--out", str(mine), "--quiet"]) == 1
    assert "holds files reflearn did not write (thesis.tex)" in capsys.readouterr().err
    assert sorted(p.name for p in mine.iterdir()) == ["thesis.tex"]
    link = tmp_path / "link"
    link.symlink_to(mine)
    assert main(["run", str(path), "--out", str(link), "--quiet", "--force"]) == 1
    assert "is a link" in capsys.readouterr().err
    assert main(["run", str(path), "--out", str(mine), "--quiet", "--force"]) == 0
    assert (mine / "thesis.tex").read_text() == "keep me" and (mine / "metrics.json").exists()


def test_export_over_a_special_file_a_link_or_the_runs_records_is_refused(a_run, tmp_path, capsys):
    work, run = a_run
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    target = tmp_path / "kept.csv"
    target.write_text("someone's table\n")
    link = tmp_path / "link.csv"
    link.symlink_to(target)
    before = digest(run)
    cases = [(fifo, [], "is a device or other special file"), (fifo, ["--force"], "is a device or other special"),
             (link, ["--force"], "is a link"), (run / "metrics.json", ["--force"], "is a record of the run"),
             (target, [], "exists: give a new file as --out, or --force")]
    for out, extra, message in cases:
        capsys.readouterr()
        assert main(["export", str(run), "--reference", "csv", "--out", str(out), *extra]) == 1, out
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, err
    assert digest(run) == before and target.read_text() == "someone's table\n"
    assert fifo.is_fifo() and link.is_symlink()
    assert main(["export", str(run), "--reference", "csv", "--out", str(target), "--force"]) == 0
    assert target.read_text() != "someone's table\n"


def test_identify_into_a_folder_of_other_files_is_refused_and_into_its_own_allowed(fmus, tmp_path, capsys):
    scen = Path(__file__).resolve().parents[1] / "scenarios" / "identify.toml"
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    assert main(["identify", str(scen), "--out", str(mine), "--no-plot"]) == 1
    assert "holds files reflearn did not write (notes.txt)" in capsys.readouterr().err
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]
    own = tmp_path / "own"
    assert main(["identify", str(scen), "--out", str(own), "--no-plot"]) == 0
    assert main(["identify", str(scen), "--out", str(own), "--no-plot"]) == 0          # its own folder again
    assert main(["identify", str(scen), "--out", str(mine), "--no-plot", "--force"]) == 0
    assert (mine / "notes.txt").read_text() == "keep me" and (mine / "identify.json").exists()
