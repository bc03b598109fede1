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
    plant = make_plant(resolved.plant)
    model_dir = ensure_model(resolved, resolved.methods[0], plant, log=lambda *_: None).path
    return resolved, plant, model_dir, path


WIN64 = [(2, "win64"), (3, "x86_64-windows")]      # (FMI version, binaries folder)


def win64_dll_dump(fmu, folder: str, model: str, tmp_path) -> str:
    """`objdump -p` of the FMU's win64 DLL (skips where the cross tools or the DLL are missing);
    asserts it is a PE32+ DLL that imports nothing but the Windows system DLLs."""
    import re
    import shutil
    import subprocess
    import zipfile
    objdump = shutil.which("x86_64-w64-mingw32-objdump")
    if objdump is None:
        pytest.skip("x86_64-w64-mingw32-objdump not installed (apt-get install gcc-mingw-w64-x86-64)")
    member = f"binaries/{folder}/{model}.dll"
    with zipfile.ZipFile(fmu) as z:
        if member not in z.namelist():
            pytest.skip("the build skipped win64 (no cross compiler when it ran)")
        z.extract(member, tmp_path)
    dump = subprocess.run([objdump, "-p", str(tmp_path / member)], capture_output=True, text=True).stdout
    assert "pei-x86-64" in dump and "PE32+" in dump
    dlls = {d.lower() for d in re.findall(r"DLL Name: (\S+)", dump)}
    system = re.compile(r"^(kernel32|msvcrt|ucrtbase|api-ms-win-[a-z0-9-]+)\.dll$")
    assert dlls and all(system.match(d) for d in dlls), dlls
    return dump


def fmi_names(version: int, functions) -> list[str]:
    """FMI function names as exported: fmi2Instantiate / fmi3InstantiateCoSimulation, ..."""
    return [f"fmi{version}" + ("InstantiateCoSimulation" if version == 3 and f == "Instantiate" else f)
            for f in functions]
