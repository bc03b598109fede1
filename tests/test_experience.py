"""Learning from earlier runs (issue 27, part 2): [dnn] from_runs and `reflearn train --from-runs` add the kept
iteration of every learning method of finished run folders to the inverse DNN's training runs. Real FMUs, real torch
training, real run folders."""
import json

from reflearn.cli import main
from reflearn.results import RunFolder

from conftest import SMALL_DNN

TASK = """
[trajectory]
kind = "sine"
wave = { frequency = 100.0, amplitude = 5.0, periods = 10 }
"""
METHODS = """
[[method]]
name = "PID"
iterations = 1
[[method]]
name = "NO-ILC"
learner = "ilc_norm_optimal"
[[method]]
name = "DNN"
generator = "dnn"
iterations = 1
"""


def _scenario(tmp_path, name="s.toml", extra=""):
    text = SMALL_DNN.format(iters=4).replace("[trajectory]\nseed = 1000\nduration = 1.0\n", "")
    path = tmp_path / name
    path.write_text(text + TASK + METHODS + extra)
    return path


def _first_trial(run_dir, method="DNN") -> float:
    return RunFolder(run_dir).read_metrics().methods[method].iterations[0].e_rms


def test_a_dnn_trained_with_a_run_of_the_task_starts_it_better(fmus, in_tmp, capsys):
    path = _scenario(in_tmp)
    assert main(["run", str(path), "--set", 'run.out="first"']) == 0
    without = _first_trial(in_tmp / "first")
    capsys.readouterr()
    assert main(["train", str(path), "--from-runs", "first"]) == 0
    out = capsys.readouterr()
    model = in_tmp / out.out.splitlines()[0]
    key = json.loads((model / "model.json").read_text())["key"]
    assert key["from_runs"]["iterations"] == 1            # NO-ILC's kept iteration (PID and DNN learn nothing)
    assert "from_runs" not in key["dnn"]                  # keyed by the pairs' data, not the folders' paths
    runs = json.dumps([str((in_tmp / "first").resolve())])
    assert f"from_runs = {runs}" in out.err
    # the run that names the same runs uses that model as it is
    assert main(["run", str(path), "--set", 'run.out="second"', "--set", f"dnn.from_runs={runs}"]) == 0
    used = json.loads((in_tmp / "second" / "metrics.json").read_text())["methods"]["DNN"]["model"]
    assert used.endswith(model.name)
    assert "training the DNN" not in capsys.readouterr().err
    assert _first_trial(in_tmp / "second") < 0.8 * without


def test_a_run_on_another_stage_or_not_a_run_is_refused_naming_it(fmus, in_tmp, capsys):
    path = _scenario(in_tmp)
    assert main(["run", str(path), "--set", 'run.out="stiff"', "--set", "plant.parameters.Ki=3000",
                 "--set", "run.iterations=1"]) == 0
    capsys.readouterr()
    assert main(["train", str(path), "--from-runs", "stiff"]) == 1
    err = capsys.readouterr().err
    assert "dnn.from_runs" in err and "stiff/scenario.json" in err and "Ki = 3000.0, here its start value" in err
    assert main(["train", str(path), "--from-runs", "nowhere"]) == 1
    assert "nowhere: not a folder" in capsys.readouterr().err
    pid_only = in_tmp / "pid.toml"           # a run whose methods learn nothing
    pid_only.write_text(path.read_text().split('[[method]]\nname = "NO-ILC"')[0])
    assert main(["run", str(pid_only), "--set", 'run.out="pid"']) == 0
    capsys.readouterr()
    assert main(["train", str(path), "--from-runs", "pid"]) == 1
    assert "pid: no kept iteration to learn from" in capsys.readouterr().err
    (in_tmp / "empty").mkdir()
    assert main(["train", str(path), "--from-runs", "empty"]) == 1
    assert "empty/scenario.json: not found" in capsys.readouterr().err
    bad = _scenario(in_tmp, "bad.toml")
    bad.write_text(bad.read_text().replace("patience = 5", "patience = 5\nfrom_runs = 'a'"))
    assert main(["train", str(in_tmp / "bad.toml")]) == 1
    assert "dnn.from_runs" in capsys.readouterr().err
    assert not (in_tmp / "models").exists() or all(
        "from_runs" not in json.loads((m / "model.json").read_text())["key"]
        for m in (in_tmp / "models").glob("dnn-*") if (m / "model.json").exists())


def test_a_method_names_its_own_runs_relative_to_the_scenario(fmus, in_tmp):
    path = _scenario(in_tmp)
    assert main(["run", str(path), "--set", 'run.out="first"', "--set", "run.iterations=1"]) == 0
    sub = in_tmp / "sub"
    sub.mkdir()
    own = _scenario(sub, extra='[[method]]\nname = "Runs-DNN"\ngenerator = "dnn"\niterations = 1\n'
                              'generator_options = { from_runs = ["../first"] }\n')
    assert main(["run", str(own), "--set", 'run.out="second"', "--set", "run.iterations=1"]) == 0
    scenario_json = json.loads((in_tmp / "second" / "scenario.json").read_text())
    method = next(m for m in scenario_json["method"] if m["name"] == "Runs-DNN")
    assert method["generator_options"]["from_runs"] == [str((in_tmp / "first").resolve())]
    models = json.loads((in_tmp / "second" / "metrics.json").read_text())["methods"]
    assert models["Runs-DNN"]["model"] != models["DNN"]["model"]       # the same [dnn], other training runs
