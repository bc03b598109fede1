"""What this version makes is still found by the next one, which adds a scenario key with a default: a run
folder resumes, a trained DNN is reused, a sweep case's digest is the same (Scenario.digest hashes the keys
that differ from their defaults). The next version is made here for real: the section's dataclass with one
more key, put in place of this version's in the schema the scenario is read with."""
from __future__ import annotations      # the next version's key is annotated as the package's are

import json

import pytest

from reflearn import checkpoint, scenario
from reflearn.dnn.store import ensure_model
from reflearn.master import run_scenario
from reflearn.results import RunFolder


def _next_version(monkeypatch, section: str, attr: str, base):
    """The schema with `base` (a section's dataclass) replaced by one that has a key more, default 5."""
    @scenario.section
    class Next(base):
        added_in_next_version: int = scenario.key(5, doc="a key the next version adds", min=0, max=10)

    monkeypatch.setitem(scenario.SECTIONS, section, (attr, Next))
    monkeypatch.setitem(scenario.SCHEMA, section, Next.KEYS)
    return Next


RUN = """
[run]
name = "up"
iterations = 2
out = "{out}"
[trajectory]
seed = 1000
duration = 0.3
[[method]]
name = "Online"
learner = "rbfnn"
"""


def test_a_run_folder_made_before_an_added_default_key_resumes_after_it(fmus, tmp_path, monkeypatch):
    path = tmp_path / "s.toml"
    path.write_text(RUN.format(out=tmp_path / "run"))
    before = scenario.load(path)
    root = run_scenario(before, file=path, quiet=True)
    metrics = json.loads((root / "metrics.json").read_text())
    Next = _next_version(monkeypatch, "run", "run", scenario.RunSpec)
    after = scenario.load(path)
    assert isinstance(after.run, Next) and after.run.added_in_next_version == 5
    assert "added_in_next_version" in after.to_dict()["run"]          # scenario.json holds every key
    assert after.digest() == before.digest()                          # a sweep case is the same case
    assert after.identity_dict() == before.identity_dict()
    run_scenario(after, file=path, quiet=True, resume=True)           # refused before: "the scenario changed"
    assert json.loads((root / "metrics.json").read_text())["methods"] == metrics["methods"]
    # the key set to something else is a change, and resume says which key
    changed = scenario.load(path, ["run.added_in_next_version=6"])
    assert changed.digest() != before.digest()
    with pytest.raises(scenario.ScenarioError, match=r"run\.added_in_next_version"):
        checkpoint.check_identity(RunFolder(root), checkpoint.run_identity(changed, {"plant": _plant_fmu()}), path)


def _plant_fmu():
    """The plant FMU the run recorded in its identity (so that only the scenario differs)."""
    from reflearn.wiring import resolve_fmu
    return resolve_fmu("bundled:PiezoStage")


def test_a_model_trained_before_an_added_default_key_is_reused_after_it(small_model, monkeypatch):
    resolved, plant, model_dir, path = small_model
    _next_version(monkeypatch, "dnn", "dnn", scenario.DnnSpec)
    after = scenario.load(path)
    said = []
    stored = ensure_model(after, after.methods[0], plant, log=said.append)
    assert stored.path == model_dir and not stored.mismatch and not any("training" in s for s in said), said


def test_a_run_folder_of_the_previous_digest_scheme_resumes(fmus, tmp_path):
    """Run folders made before this scheme hold every key in checkpoint/run.json: they resume too."""
    path = tmp_path / "s.toml"
    path.write_text(RUN.format(out=tmp_path / "run"))
    resolved = scenario.load(path)
    root = run_scenario(resolved, file=path, quiet=True)
    ident = root / "checkpoint" / "run.json"
    old = json.loads(ident.read_text())
    full = resolved.to_dict()
    full["run"].pop("out")
    old["scenario"] = full                 # as the previous version wrote it
    ident.write_text(json.dumps(old))
    run_scenario(resolved, file=path, quiet=True, resume=True)
