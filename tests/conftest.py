from pathlib import Path

import pytest

from reflearn.fmi import build as fmubuild

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def fmus():
    """The real built FMUs: {2: path, 3: path}."""
    fmubuild.build_all(log=lambda *_: None)
    return {v: fmubuild.fmu_path("PiezoStage", v) for v in (2, 3)}


@pytest.fixture
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


SMALL_DNN = """
[run]
name = "t"
iterations = {iters}
[trajectory]
seed = 1000
duration = 1.0
[dnn]
train_seeds = [1, 2]
train_duration = 1.0
epochs = 15
patience = 5
"""


@pytest.fixture(scope="session")
def small_model(fmus, tmp_path_factory):
    """A quickly trained DNN (2 short runs, 15 epochs): (resolved scenario, plant, model folder, scenario path)."""
    from reflearn import scenario
    from reflearn.dnn.store import ensure_model
    from reflearn.wiring import make_plant
    root = tmp_path_factory.mktemp("dnn")
    path = root / "s.toml"
    path.write_text(SMALL_DNN.format(iters=1) + "[[method]]\nname='dnn'\ngenerator='dnn'\nmodel='m'\n")
    resolved = scenario.load(path)
    plant = make_plant(resolved["plant"])
    model_dir = ensure_model(resolved, resolved["method"][0], plant, log=lambda *_: None).path
    return resolved, plant, model_dir, path
