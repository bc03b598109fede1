"""What a user of another FMI host trips over first (issue 16), on the real built FMUs."""
import argparse
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import simulate_fmu

from reflearn.fmi import build as fmubuild

TS = 1e-4
PARAMS = {"x_r": 10.0, "dist_amp": 0.5, "dist_freq": 170.0}   # a step and a sampled disturbance


def _sim(fmu, stop, h):
    return simulate_fmu(str(fmu), stop_time=stop, output_interval=h, start_values=PARAMS, output=["x", "u"])


def _aligned_at(aligned, times):
    """The sample-aligned run's outputs at the last controller sample at or before each time."""
    k = np.floor(np.asarray(times) / TS + 1e-6).astype(int)
    assert np.allclose(aligned["time"][k], k * TS)
    return aligned["x"][k], aligned["u"][k]


# --- item 1: any communication step h > 0 --------------------------------------------------

@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("h", [1.5e-4, 3.3e-5])
def test_any_step_size_gives_the_sample_aligned_outputs(fmus, version, h):
    aligned = _sim(fmus[version], 0.02, TS)
    other = _sim(fmus[version], 0.02, h)
    assert abs(other["time"][-1] - 0.02) < 1e-12 and len(other) == int(np.ceil(0.02 / h - 1e-9)) + 1   # a short last step too
    x, u = _aligned_at(aligned, other["time"])
    assert np.array_equal(other["x"], x) and np.array_equal(other["u"], u)
    common = np.isclose(other["time"] / TS, np.round(other["time"] / TS), atol=1e-6, rtol=0)
    assert common.sum() >= 3 and np.ptp(other["x"]) > 1.0


@pytest.mark.parametrize("version", [2, 3])
def test_a_short_last_step(fmus, version):
    aligned = _sim(fmus[version], 0.001, TS)
    short = _sim(fmus[version], 0.00105, TS)        # ten steps of 1e-4 s, then one of 5e-5 s
    assert len(short) == 12 and abs(short["time"][-1] - 0.00105) < 1e-12
    assert np.array_equal(short["x"][:11], aligned["x"]) and short["x"][-1] == aligned["x"][-1]


def test_libcosim_at_1_ms(fmus):
    from reflearn.fmi.libcosim import run_libcosim
    aligned = _sim(fmus[2], 0.02, TS)
    n = 21
    params = {k: v for k, v in PARAMS.items() if k != "x_r"}
    theirs = run_libcosim(fmus[2], {"x_r": np.full(n, 10.0)}, ["x", "u"], 1e-3, parameters=params)
    assert np.array_equal(theirs["x"][1:], aligned["x"][10::10]) and np.array_equal(theirs["u"][1:], aligned["u"][10::10])


# --- item 3: only the FMI functions are exported ---------------------------------------------

def _exported(binary: Path) -> set[str]:
    """The names a shared library exports: nm -D (ELF) or the PE export table (objdump -p)."""
    if binary.suffix == ".so":
        out = subprocess.run(["nm", "-D", "--defined-only", str(binary)], capture_output=True, text=True, check=True)
        return {line.split()[-1] for line in out.stdout.splitlines() if line.strip()}
    objdump = shutil.which("x86_64-w64-mingw32-objdump")
    if objdump is None:
        pytest.skip("x86_64-w64-mingw32-objdump not installed")
    dump = subprocess.run([objdump, "-p", str(binary)], capture_output=True, text=True, check=True).stdout
    table = dump.split("[Ordinal/Name Pointer] Table", 1)[1].split("\n\n", 1)[0]
    return set(re.findall(r"\]\s+(\S+)", table))


def test_only_fmi_functions_are_exported(fmus, tmp_path):
    binaries = 0
    for fmu in sorted(fmubuild.DEFAULT_OUT_DIR.glob("*.fmu")):
        version = 3 if fmu.stem.endswith("fmi3") else 2
        with zipfile.ZipFile(fmu) as z:
            members = [n for n in z.namelist() if n.startswith("binaries/")]
            z.extractall(tmp_path / fmu.stem, members)
        for member in members:
            names = _exported(tmp_path / fmu.stem / member)
            assert names and all(n.startswith(f"fmi{version}") for n in names), (fmu.name, member, names)
            assert f"fmi{version}DoStep" in names
            binaries += 1
    assert binaries >= 12
    assert _exported(fmubuild.STEPPER_LIB) == {"run_fmi2", "run_fmi3"}


def test_two_of_our_fmus_in_one_process_loaded_rtld_global(fmus, tmp_path):
    """The bug of issue 16: PiezoStage loaded RTLD_GLOBAL made Passthrough run the wrong model."""
    with zipfile.ZipFile(fmus[2]) as z:
        so = Path(z.extract("binaries/linux64/PiezoStage.so", tmp_path))
    passthrough = fmubuild.fmu_path("Passthrough", 2)
    code = (f"import ctypes; ctypes.CDLL({str(so)!r}, mode=ctypes.RTLD_GLOBAL)\n"
            "from fmpy import simulate_fmu\n"
            f"r = simulate_fmu({str(passthrough)!r}, stop_time=0.001, output_interval=1e-4, start_values={{'x_r': 3.0}})\n"
            "print(r['x'][-1])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert float(out.split()[-1]) == 3.0


# --- item 2: the same sources give the same FMU bytes ------------------------------------------

def test_rebuilding_gives_the_same_bytes(fmus, tmp_path):
    spec = fmubuild.load_spec(fmubuild.FMU_SOURCE_DIR / "PiezoStage")
    targets = ["linux64"] + (["win64"] if fmubuild.have_cross_compiler() else [])
    shas = {hashlib.sha256(fmubuild.build_fmu(spec, 2, tmp_path / d, targets).read_bytes()).hexdigest()
            for d in ("a", "b")}
    assert len(shas) == 1
    if targets == ["linux64", "win64"]:
        assert shas == {hashlib.sha256(fmus[2].read_bytes()).hexdigest()}   # and the bundled one


def _rezip(src: Path, out: Path, edit=lambda name, data: data) -> Path:
    """The same members in another order, other times and no compression: other archive bytes."""
    with zipfile.ZipFile(src) as z, zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as o:
        for info in reversed(z.infolist()):
            o.writestr(zipfile.ZipInfo(info.filename, date_time=(2020, 5, 6, 7, 8, 10)), edit(info.filename, z.read(info)))
    return out


def test_dnn_model_key_follows_the_plants_behaviour_not_its_bytes(fmus, tmp_path):
    from types import SimpleNamespace
    from reflearn.dnn.network import ModelError
    from reflearn.dnn.store import ensure_model, model_key
    from reflearn.scenario import MethodSpec, parse
    resolved = parse({"run": {"name": "t"}, "dnn": {"epochs": 1}})
    stored = MethodSpec(name="m", model=str(tmp_path / "m"))
    plant = lambda path, **p: SimpleNamespace(path=path, parameters={"k": 1.0, **p}, step=TS)
    repacked = _rezip(fmus[2], tmp_path / "repacked.fmu")
    assert repacked.read_bytes() != fmus[2].read_bytes()
    key = model_key(resolved.dnn, plant(fmus[2]))
    assert model_key(resolved.dnn, plant(repacked)) == key and "plant_sources_sha256" in key
    patched = _rezip(fmus[2], tmp_path / "patched.fmu",
                     lambda n, d: d.replace(b"S.y = axis_measure(&S, &p);", b"S.y = 2 * axis_measure(&S, &p);") if n == "sources/model.c" else d)
    model_dir = tmp_path / "m"
    model_dir.mkdir()
    (model_dir / "model.json").write_text(json.dumps({"key": key}))
    assert ensure_model(resolved, stored, plant(repacked)).path == model_dir
    with pytest.raises(ModelError, match=r"trained on a different plant_sources_sha256 \(the plant's C sources\);"):
        ensure_model(resolved, stored, plant(patched))
    with pytest.raises(ModelError, match=r"plant_parameters.k \(1.0 -> 1.2\)"):
        ensure_model(resolved, stored, plant(fmus[2], k=1.2))


# --- item 7: what a tool reads from the model description ----------------------------------

def test_model_descriptions_say_dependencies_log_categories_and_documentation(fmus):
    import xml.etree.ElementTree as ET
    for fmu in sorted(fmubuild.DEFAULT_OUT_DIR.glob("*.fmu")):
        with zipfile.ZipFile(fmu) as z:
            root = ET.fromstring(z.read("modelDescription.xml"))
            html = z.read("documentation/index.html").decode()
        assert root.get("author") and "any h > 0" in root.get("description"), fmu.name
        cats = {c.get("name") for c in root.iter("Category")}
        assert cats == {"logEvents", "logStatusError"}, fmu.name
        outputs = root.findall("ModelStructure/Outputs/Unknown") + root.findall("ModelStructure/Output")
        assert outputs and all(u.get("dependencies") is not None for u in outputs), fmu.name
        variables = [v for v in root.iter() if v.get("causality") in ("input", "output", "parameter")]
        assert all(v.get("description") for v in variables), fmu.name
        assert all(f"<td>{v.get('name')}</td>" in html for v in variables), fmu.name



# --- item 7: the command line ----------------------------------------------------------------

def _parsers(parser, path="reflearn"):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, f"{path} {name}")


def test_every_option_has_help_and_there_is_a_version(capsys):
    from reflearn import __version__
    from reflearn.cli import main, make_parser
    missing = [f"{path} {a.option_strings or a.dest}" for path, p in _parsers(make_parser()) for a in p._actions
               if not a.help and not isinstance(a, argparse._SubParsersAction)]
    assert missing == []
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"reflearn {__version__}"


def test_info_json(fmus, capsys):
    from reflearn.cli import main
    assert main(["info", str(fmus[2]), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["step"] == TS and info["model"] == "PiezoStage"
    assert {"signal": "x_r", "variable": "x_r", "causality": "input", "scale": 1.0} in info["signals"]
    assert any(p["name"] == "noise_rms" and p["unit"] == "um" and p["description"] for p in info["parameters"])


def test_validate_takes_a_step_where_the_fmu_has_none(fmus, tmp_path, capsys):
    from reflearn.cli import main
    bare = fmubuild.repack(fmus[2], tmp_path / "NoStep.fmu", {},
                           lambda md: md.replace(' stepSize="0.0001"', "", 1))
    assert main(["validate", str(bare), "--json"]) == 1
    checks = {c["name"]: c for c in json.loads(capsys.readouterr().out)["checks"]}
    assert checks["step size"]["status"] == "fail" and "--step SECONDS" in checks["step size"]["fix"]
    assert main(["validate", str(bare), "--step", "1e-4", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["behaviour"]["sample_time"] == TS and "\nstep = 0.0001\n" in rep["snippet"]


# --- item 8: a stepper that cannot load is an error ----------------------------------------

def test_a_stepper_that_cannot_be_built_is_an_error_not_a_fallback(fmus, monkeypatch):
    from reflearn.fmi import component
    from reflearn.fmi.component import FmuComponent, FmuError

    def broken(**_):
        raise fmubuild.BuildError("compiling libreflearn_stepper.so with gcc failed:\nstepper.c:1: error")
    monkeypatch.setattr(component, "_STEPPER", [])
    monkeypatch.setattr(component, "build_stepper", broken)
    comp = FmuComponent(fmus[2])
    with pytest.raises(FmuError, match=r"^the C stepper \(stepper.c\) cannot be built or loaded: compiling "
                                       r"libreflearn_stepper.so with gcc failed:; install gcc"):
        comp.simulate({"x_r": np.zeros(10)})
    comp.close()
    monkeypatch.setattr(component, "build_stepper", lambda **_: None)
    comp = FmuComponent(fmus[2])
    with pytest.raises(FmuError, match="cannot be built or loaded: gcc not found"):
        comp.simulate({"x_r": np.zeros(10)})
    comp.close()
    slow = FmuComponent(fmus[2], per_step=True)      # asked for: the Python loop
    assert len(slow.simulate({"x_r": np.zeros(10)})["x"]) == 10
    slow.close()


# --- item 8: a non-editable install works away from the checkout ---------------------------

def test_pip_install_non_editable_runs_hybrid_away_from_the_checkout(fmus, tmp_path):
    """`pip install .` (here --no-deps --no-build-isolation: the test venv has the dependencies)
    builds the FMUs and the stepper into reflearn/_data; the run finds them there, not in a checkout."""
    src, target, work = tmp_path / "src", tmp_path / "site", tmp_path / "work"
    for name in ("fmus", "python"):
        shutil.copytree(fmubuild.REPO_ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    for name in ("pyproject.toml", "setup.py", "README.md"):
        shutil.copy(fmubuild.REPO_ROOT / name, src / name)
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--target", str(target), str(src)], check=True, capture_output=True)
    shutil.rmtree(src)
    work.mkdir()
    code = ("import sys, reflearn.cli as c; from reflearn.fmi import build as b\n"
            "print(c.__file__, b.INSTALLED, b.bundled_fmu(), b.STEPPER_LIB, flush=True)\n"
            f"sys.exit(c.main(['run', {str(fmubuild.REPO_ROOT / 'scenarios/hybrid.toml')!r}, '--quiet', '--out', 'r',"
            " '--set', 'run.iterations=2', '--set', 'trajectory.duration=0.3', '--set', 'dnn.train_seeds=[1]',"
            " '--set', 'dnn.train_duration=0.3', '--set', 'dnn.epochs=2']))")
    env = {**os.environ, "PYTHONPATH": str(target)}
    proc = subprocess.run([sys.executable, "-c", code], cwd=work, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    module, installed, fmu, stepper = proc.stdout.split()[:4]
    data = target / "reflearn" / "_data"
    assert module.startswith(str(target)) and installed == "True"
    assert fmu == str(data / "build/fmus/PiezoStage_fmi2.fmu") and stepper == str(data / "build/lib/libreflearn_stepper.so")
    assert json.loads((work / "r/metrics.json").read_text())["methods"]["Hybrid"]["final_iteration"] >= 1
