"""`reflearn tasks`: a scenario's methods on a table of tasks and stages (issue 26's task table), real FMUs."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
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


def run_table(tmp_path, text: str) -> tuple:
    """Writes the table `text`, runs it in tmp_path/out on 2 workers; its path, its out folder and tasks.md's
    rows starting "| sine" as lists of cells (the task's name first)."""
    path = tmp_path / "table.toml"
    path.write_text(text)
    assert main(["tasks", str(path), "--out", str(tmp_path / "out"), "--workers", "2"]) == 0
    rows = [[c.strip() for c in r.split("|")[1:-1]]
            for r in (tmp_path / "out" / "tasks.md").read_text().splitlines() if r.startswith("| sine")]
    return path, tmp_path / "out", rows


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


def sine_task(frequency: int, source: str = "") -> str:
    """A [[task]] of a 5 um sine, 10 periods, named "sine F Hz"; with `source`, a changed task of that one."""
    where = f'source = "{source}"\n' if source else ""
    return (f'[[task]]\nname = "sine {frequency} Hz"\n{where}trajectory = {{ kind = "sine", wave = '
            f'{{ frequency = {frequency:.1f}, amplitude = 5.0, periods = 10 }} }}\n')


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
""" + sine_task(150, source="sine 100 Hz") + sine_task(100)


def test_a_changed_task_runs_after_its_source_and_starts_from_its_run(fmus, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path, out, cells = run_table(tmp_path, CHANGED)
    rows = {r[0]: r[1:] for r in cells}
    assert rows["sine 100 Hz"][1] == "-" and rows["sine 100 Hz"][-1] == "-"     # a source row has no transfer
    pid, transferred = float(rows["sine 150 Hz"][0]), float(rows["sine 150 Hz"][1])
    assert transferred < pid / 10
    scenario_json = (out / "scenario_s_plant" / "sine_150_Hz" / "scenario.json").read_text()
    assert str((out / "scenario_s_plant" / "sine_100_Hz").resolve()) in scenario_json
    path.write_text(CHANGED.replace('source = "sine 100 Hz"', 'source = "sine 99 Hz"'))
    with pytest.raises(ScenarioError, match=r"task\[0\]\.source.*sine 99 Hz"):
        read_table(path)


OTHERS = BASE + """[dnn]
train_seeds = [1, 2]
train_duration = 1.0
epochs = 10
[[method]]
name = "NO-ILC"
learner = "ilc_norm_optimal"
[[method]]
name = "Runs-DNN"
generator = "dnn"
iterations = 1
[table]
first = ["PID", "Runs-DNN"]
learning = []
trials = [1]
target = "PID"
from_other_tasks = ["Runs-DNN"]
""" + sine_task(100) + sine_task(150)


def test_a_dnn_learns_from_the_other_rows_runs_and_never_its_own(fmus, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path, out, rows = run_table(tmp_path, OTHERS)
    stage = out / "scenario_s_plant"
    base = json.loads((stage / "sine_100_Hz" / "scenario.json").read_text())
    assert [m["name"] for m in base["method"]] == ["PID", "NO-ILC"]   # the others' methods run apart, after
    for task, other in (("sine_100_Hz", "sine_150_Hz"), ("sine_150_Hz", "sine_100_Hz")):
        late = json.loads((stage / f"{task}_others" / "scenario.json").read_text())
        assert [m["name"] for m in late["method"]] == ["Runs-DNN"]
        assert late["method"][0]["generator_options"]["from_runs"] == [str((stage / other).resolve())]
    assert len(rows) == 2 and all(float(r[2]) < float(r[1]) for r in rows)     # Runs-DNN's first trial below the PID's
    # scripts/experience_curve.py (docs/tasks.md's curve): k = 1 is the table's own case, so its figure is the row's
    script = Path(__file__).resolve().parents[1] / "scripts" / "experience_curve.py"
    proc = subprocess.run([sys.executable, str(script), str(path), "--held-out", "sine 150 Hz", "--counts", "0,1",
                           "--out", str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    curve = {c[1].strip(): c[2].strip() for c in (r.split("|") for r in proc.stdout.splitlines())
             if len(c) > 2 and c[1].strip() in ("0", "1")}
    assert curve["1"] == dict((r[0], r[2]) for r in rows)["sine 150 Hz"] and float(curve["0"]) > 0
    assert (stage / "sine_150_Hz_0_runs" / "metrics.json").exists()
    # --leave-one-out: each task held out in turn; with its one other task's run it is the table's own case again
    proc = subprocess.run([sys.executable, str(script), str(path), "--leave-one-out", "--counts", "0,1",
                           "--out", str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = {c[1].strip(): [v.strip() for v in c[2:-1]] for c in (r.split("|") for r in proc.stdout.splitlines())
             if len(c) > 3}
    assert {name: e[1] for name, e in lines.items() if name.startswith("sine")} == {r[0]: r[2] for r in rows}
    table_rows = {r[0]: float(r[2]) / float(lines[r[0]][0]) for r in rows}
    geo = float(np.exp(np.mean(np.log(list(table_rows.values())))))
    mean = lines["geometric mean against k = 0"]
    assert mean[0] == "1.000" and abs(float(mean[1]) - geo) < 0.01, (mean, geo)      # from the rounded rows
    assert lines["tasks lower than at k = 0"] == ["0 of 2", f"{sum(v < 1 for v in table_rows.values())} of 2"]
    assert (stage / "sine_100_Hz_1_others" / "metrics.json").exists()
    bad = subprocess.run([sys.executable, str(script), str(path), "--held-out", "sine 9 Hz"], capture_output=True,
                         text=True)
    assert bad.returncode == 2 and "--held-out: no task named 'sine 9 Hz'" in bad.stderr
    path.write_text(OTHERS.replace('from_other_tasks = ["Runs-DNN"]', 'from_other_tasks = ["PID"]'))
    with pytest.raises(ScenarioError, match=r"table\.from_other_tasks.*PID"):
        read_table(path)


FROM_SOURCE = BASE + """[dnn]
train_seeds = [1, 2]
train_duration = 1.0
epochs = 10
[[method]]
name = "NO-ILC"
learner = "ilc_norm_optimal"
[[method]]
name = "Source-DNN"
generator = "dnn"
iterations = 1
[table]
first = ["PID", "Source-DNN"]
learning = ["NO-ILC"]
trials = [1, 2]
target = "NO-ILC"
from_source = ["Source-DNN"]
""" + sine_task(150, source="sine 100 Hz") + sine_task(100)


def test_a_changed_tasks_dnn_learns_from_its_sources_run(fmus, tmp_path, monkeypatch):
    """[table] from_source: on a changed row the method's DNN is trained with its source row's run added (the
    NO-ILC's kept iteration there), on a source row it is left out; a method without a DNN is refused."""
    monkeypatch.chdir(tmp_path)
    path, out, cells = run_table(tmp_path, FROM_SOURCE)
    stage = out / "scenario_s_plant"
    rows = {r[0]: r[1:] for r in cells}
    assert rows["sine 100 Hz"][1] == "-" and float(rows["sine 150 Hz"][1]) < float(rows["sine 150 Hz"][0])
    source_methods = json.loads((stage / "sine_100_Hz" / "scenario.json").read_text())["method"]
    assert [m["name"] for m in source_methods] == ["PID", "NO-ILC"]
    changed = {m["name"]: m for m in json.loads((stage / "sine_150_Hz" / "scenario.json").read_text())["method"]}
    assert changed["Source-DNN"]["generator_options"]["from_runs"] == [str((stage / "sine_100_Hz").resolve())]
    model = json.loads((stage / "sine_150_Hz" / "metrics.json").read_text())["methods"]["Source-DNN"]["model"]
    assert "from_runs" in json.loads((Path(model) / "model.json").read_text())["key"]
    path.write_text(FROM_SOURCE.replace('from_source = ["Source-DNN"]', 'from_source = ["NO-ILC"]'))
    with pytest.raises(ScenarioError, match=r"table\.from_source.*NO-ILC"):
        read_table(path)
