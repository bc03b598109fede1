"""`reflearn tasks`: a scenario's methods on a table of tasks and stages (issue 26's task table), real FMUs."""
import pytest

from reflearn.cli import main
from reflearn.scenario import ScenarioError
from reflearn.tools.tasks import BEGIN, END, read_table

BASE = """
[run]
name = "t"
iterations = 2
[plant]
fmu = "bundled:PiezoStage"
[[method]]
name = "PID"
iterations = 1
"""
TABLE = BASE + """[[method]]
name = "NO-ILC"
learner = "ilc_norm_optimal"
[table]
first = ["PID"]
learning = ["NO-ILC"]
trials = [1, 2]
target = "{target}"
[[stage]]
name = "nominal"
[[stage]]
name = "stiff"
set = ["plant.parameters.Ki=3000"]
[[task]]
name = "sine 200 Hz"
trajectory = {{ kind = "sine", wave = {{ frequency = 200.0, amplitude = 5.0, periods = 10 }} }}
[[task]]
name = "triangle 50 Hz"
trajectory = {{ kind = "triangle", wave = {{ frequency = 50.0, amplitude = 5.0, periods = 2 }} }}
"""


def test_the_table_runs_every_task_on_every_stage_and_a_rerun_runs_nothing(fmus, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)          # the identified models go to models/ here
    path = tmp_path / "table.toml"
    path.write_text(TABLE.format(target="NO-ILC"))
    doc = tmp_path / "doc.md"
    doc.write_text("# Tasks\n\nProse kept.\n")
    assert main(["tasks", str(path), "--out", str(tmp_path / "out"), "--doc", str(doc), "--workers", "2"]) == 0
    text = (tmp_path / "out" / "tasks.md").read_text()
    for name in ("### nominal", "### stiff", "| sine 200 Hz |", "| triangle 50 Hz |", "NO-ILC 1/2"):
        assert name in text
    rows = [r for r in text.splitlines() if r.startswith("| sine") or r.startswith("| triangle")]
    assert len(rows) == 4 and not any("not run" in r for r in rows)
    cells = rows[0].split("|")          # | task | PID 1 | NO-ILC 1/2 | target |
    pid, learnt = float(cells[2]), float(cells[3].split("/")[1])
    assert learnt < pid                       # NO-ILC's trial 2 below the PID on the 200 Hz sine
    assert (tmp_path / "out" / "stiff" / "sine_200_Hz" / "report.md").exists()
    assert doc.read_text().startswith("# Tasks\n\nProse kept.\n") and BEGIN in doc.read_text()
    capsys.readouterr()
    assert main(["tasks", str(path), "--out", str(tmp_path / "out"), "--doc", str(doc)]) == 0
    assert "2 tasks, 2 finished, 0 to run" in capsys.readouterr().err
    assert doc.read_text().count(BEGIN) == 1 and doc.read_text().count(END) == 1
    # --only runs one task again (none here: finished) and the table still shows the others
    assert main(["tasks", str(path), "--out", str(tmp_path / "out"), "--only", "sine 200 Hz"]) == 0
    again = (tmp_path / "out" / "tasks.md").read_text()
    assert "| triangle 50 Hz |" in again and "not run" not in again


def test_a_bad_table_is_refused_naming_its_key(tmp_path):
    path = tmp_path / "table.toml"
    path.write_text(TABLE.format(target="Hybrid"))
    with pytest.raises(ScenarioError, match="table.target.*Hybrid"):
        read_table(path)
    path.write_text(TABLE.format(target="NO-ILC").split("[[task]]")[0])
    with pytest.raises(ScenarioError, match="task"):
        read_table(path)


CHANGED = BASE + """[[method]]
name = "Combined"
generator = "linear_inverse"
learner = "ilc_norm_optimal"
[[method]]
name = "Transferred"
generator = "reference"
iterations = 1
[table]
first = ["PID", "Transferred"]
learning = ["Combined"]
trials = [1, 2]
target = ["Combined", "Transferred"]
[[task]]
name = "sine 150 Hz"
source = "sine 100 Hz"
trajectory = { kind = "sine", wave = { frequency = 150.0, amplitude = 5.0, periods = 10 } }
[[task]]
name = "sine 100 Hz"
trajectory = { kind = "sine", wave = { frequency = 100.0, amplitude = 5.0, periods = 10 } }
"""


def test_a_changed_task_runs_after_its_source_and_starts_from_its_run(fmus, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "table.toml"
    path.write_text(CHANGED)
    assert main(["tasks", str(path), "--out", str(tmp_path / "out")]) == 0
    rows = {r.split("|")[1].strip(): [c.strip() for c in r.split("|")[2:-1]]
            for r in (tmp_path / "out" / "tasks.md").read_text().splitlines() if r.startswith("| sine")}
    assert rows["sine 100 Hz"][1] == "-" and rows["sine 100 Hz"][-1] == "-"     # a source row has no transfer
    pid, transferred = float(rows["sine 150 Hz"][0]), float(rows["sine 150 Hz"][1])
    assert transferred < pid / 10
    scenario_json = (tmp_path / "out" / "scenario_s_plant" / "sine_150_Hz" / "scenario.json").read_text()
    assert str((tmp_path / "out" / "scenario_s_plant" / "sine_100_Hz").resolve()) in scenario_json
    path.write_text(CHANGED.replace('source = "sine 100 Hz"', 'source = "sine 99 Hz"'))
    with pytest.raises(ScenarioError, match=r"task\[0\]\.source.*sine 99 Hz"):
        read_table(path)
