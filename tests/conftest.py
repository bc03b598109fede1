from pathlib import Path

import numpy as np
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


class FmuStepper:
    """One instance of a real FMU (FMI 2 or 3 co-simulation) stepped through fmpy, one communication step
    of `step` seconds at a time: parameters and the first inputs are set in initialisation mode, then
    inputs[k] is set before the step from t_k and the outputs are read after it (at t_{k+1})."""

    def __init__(self, path, params=None, start_inputs=None, step=1e-4):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave
        md = read_model_description(str(path))
        self.v3 = md.fmiVersion.startswith("3")
        self.variables = {v.name: v for v in md.modelVariables}
        self.vr = {n: v.valueReference for n, v in self.variables.items()}
        self.step, self.k = step, 0
        cls = FMU3Slave if self.v3 else FMU2Slave
        self.slave = cls(guid=md.guid, unzipDirectory=extract(str(path)),
                         modelIdentifier=md.coSimulation.modelIdentifier, instanceName="test")
        self.slave.instantiate()
        if self.v3:
            self.slave.enterInitializationMode(startTime=0.0)
        else:
            self.slave.setupExperiment(startTime=0.0)
            self.slave.enterInitializationMode()
        for name, value in {**(params or {}), **(start_inputs or {})}.items():
            self.set(name, value)
        self.slave.exitInitializationMode()
        self._set = self.slave.setFloat64 if self.v3 else self.slave.setReal
        self._get = self.slave.getFloat64 if self.v3 else self.slave.getReal

    def set(self, name, value):
        if self.variables[name].type in ("Integer", "Int32"):
            (self.slave.setInt32 if self.v3 else self.slave.setInteger)([self.vr[name]], [int(value)])
        else:
            (self.slave.setFloat64 if self.v3 else self.slave.setReal)([self.vr[name]], [float(value)])

    def get(self, names):
        return self._get([self.vr[n] for n in names])

    def run(self, inputs, outputs, n=None):
        """inputs: name -> array (or scalar, held); the outputs after each of n steps: name -> array."""
        n = n if n is not None else len(np.atleast_1d(next(iter(inputs.values()))))
        names = list(inputs)
        vrs = [self.vr[m] for m in names]
        cols = np.column_stack([np.broadcast_to(np.asarray(inputs[m], float), (n,)) for m in names]) if names else None
        ovr = [self.vr[m] for m in outputs]
        out = np.empty((n, len(outputs)))
        for i in range(n):
            if names:
                self._set(vrs, list(cols[i]))
            self.slave.doStep(self.k * self.step, self.step)
            self.k += 1
            out[i] = self._get(ovr)
        return {m: out[:, j] for j, m in enumerate(outputs)}

    def get_state(self):
        return self.slave.getFMUState() if self.v3 else self.slave.getFMUstate()

    def set_state(self, state, k):
        (self.slave.setFMUState if self.v3 else self.slave.setFMUstate)(state)
        self.k = k

    def serialize(self, state) -> bytes:
        return self.slave.serializeFMUState(state) if self.v3 else self.slave.serializeFMUstate(state)

    def deserialize(self, blob: bytes):
        return self.slave.deserializeFMUState(blob) if self.v3 else self.slave.deSerializeFMUstate(blob)

    def free_state(self, state):
        (self.slave.freeFMUState if self.v3 else self.slave.freeFMUstate)(state)

    def close(self):
        self.slave.terminate()
        self.slave.freeInstance()


def step_fmu(path, inputs, outputs, params=None, n=None, step=1e-4):
    """Run a fresh instance of the FMU over the inputs (FmuStepper.run); the first samples are the start inputs."""
    first = {k: float(np.atleast_1d(np.asarray(v, float))[0]) for k, v in inputs.items()}
    s = FmuStepper(path, params, first, step)
    try:
        return s.run(inputs, outputs, n)
    finally:
        s.close()


def rebuilt_with_fmpy(fmu, tmp_path, name: str):
    """The FMU rebuilt from the sources inside it by `fmpy compile` (its binaries removed first)."""
    import shutil
    import zipfile
    from fmpy.build import build_platform_binary
    from reflearn.fmi.archive import safe_extract
    src = tmp_path / f"unzipped_{name}"
    safe_extract(fmu, src)
    shutil.rmtree(src / "binaries")
    build_platform_binary(src)
    rebuilt = tmp_path / f"{name}.fmu"
    with zipfile.ZipFile(rebuilt, "w") as z:
        for p in src.rglob("*"):
            if p.is_file():
                z.write(p, p.relative_to(src).as_posix())
    return rebuilt


def fmpy_start_error(fmu, start_values: dict) -> str:
    """What fmpy.simulate_fmu prints when the FMU refuses these start values (asserts it fails)."""
    import subprocess
    import sys
    proc = subprocess.run([sys.executable, "-c", (
        "from fmpy import simulate_fmu\n"
        f"simulate_fmu(r'{fmu}', stop_time=0.01, start_values={start_values!r}, debug_logging=True)\n")],
        capture_output=True, text=True)
    assert proc.returncode != 0
    return proc.stdout + proc.stderr


@pytest.fixture(scope="module")
def hybrid_trial(fmus, tmp_path_factory):
    """A trial folder of scenarios/trial_hybrid.toml (shortened, x_r = x_d first) after trial 1 played on
    scripts/simulated_stage.py ("one"), and the recording of its trial 2 ("rec_2.csv"), in a fresh folder."""
    import os
    import sys
    from reflearn.cli import main
    sys.path.insert(0, str(REPO / "scripts"))
    from simulated_stage import play
    root = tmp_path_factory.mktemp("hybrid_trial")
    here = os.getcwd()
    os.chdir(root)
    try:
        assert main(["trial", "start", str(REPO / "scenarios" / "trial_hybrid.toml"), "--out", "one",
                     "--set", "trajectory.duration=0.3", "--set", 'method.generator="identity"']) == 0
        play(root / "one" / "Hybrid" / "reference_001.txt", 1, root / "rec_1.csv")
        assert main(["trial", "update", "one", str(root / "rec_1.csv")]) == 0
        play(root / "one" / "Hybrid" / "reference_002.txt", 2, root / "rec_2.csv")
    finally:
        os.chdir(here)
    return root


def libcosim_observe(ex, idx: int, vr: int, n: int) -> np.ndarray:
    """Step a libcosim execution n - 1 times; slave idx's real variable vr after each step, at t_1 .. t_n-1
    (x[0], before the first step, is not observable: NaN)."""
    from libcosimpy.CosimObserver import CosimObserver
    obs = CosimObserver.create_last_value()
    ex.add_observer(observer=obs)
    x = np.full(n, np.nan)
    for k in range(n - 1):
        assert ex.step(), f"libcosim step {k} failed"
        x[k + 1] = obs.last_real_values(idx, [vr])[0]
    return x


def assert_omsimulator_reads(ssd_text: str, step: float, provenance: bool) -> None:
    """What OMSimulator (3.0, checked by hand: docs/other-hosts.md) needs of an SSD: no annotation at the root
    (it refuses any as a "wrong xml schema"), and the system's first annotation its fixed-step master at the
    run's step (it reads only the first; without one it cannot make the system); our provenance after it."""
    import xml.etree.ElementTree as ET
    from reflearn.export.system import NS
    root = ET.fromstring(ssd_text)
    assert root.find("ssd:Annotations", NS) is None
    annotations = root.find("ssd:System/ssd:Annotations", NS).findall("ssc:Annotation", NS)
    assert annotations[0].get("type") == "org.openmodelica"
    master = annotations[0].find("oms:Annotations/oms:SimulationInformation/oms:FixedStepMaster", NS)
    assert float(master.get("stepSize")) == step
    assert [a.get("type") for a in annotations[1:]] == (["org.reflearn.provenance"] if provenance else [])
