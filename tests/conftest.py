import os
from pathlib import Path

import pytest

from reflearn import fmubuild

REPO = Path(__file__).resolve().parents[1]


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", help="run the long paper scenarios too")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="long run: pass --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def fmus():
    """The real built FMUs: {2: path, 3: path}."""
    fmubuild.build_all(log=lambda *_: None)
    return {v: fmubuild.fmu_path("PiezoStage", v) for v in (2, 3)}


@pytest.fixture
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path
