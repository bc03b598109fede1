"""`reflearn validate` on our FMUs, a vendor-style FMU, and FMUs broken on purpose."""
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from reflearn.fmi.build import build_folder
from reflearn.tools.validate import FAIL, validate

BROKEN = Path(__file__).parent / "broken_fmus"


@pytest.fixture(scope="module")
def faulty(tmp_path_factory):
    out = tmp_path_factory.mktemp("faulty")
    return {name: build_folder(BROKEN / f"{name}Stage", out, (2,))[0]
            for name in ("Faulty", "Nan", "Segfault", "Hang", "Exit", "Unstable", "NonRepeatable")}


def edited(src: Path, dst: Path, replace=(), drop=None, extra=None) -> Path:
    """A copy of an FMU with its model description edited, entries dropped or added."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            if drop and item.filename.startswith(drop):
                continue
            data = zin.read(item)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                for old, new in replace:
                    assert old in text, old
                    text = text.replace(old, new)
                data = text.encode()
            zout.writestr(item, data)
        for name, data in (extra or {}).items():
            zout.writestr(name, data)
    return dst


def failed(rep):
    return [c for c in rep.checks if c.status == FAIL]


def the_failure(rep, name):
    fails = failed(rep)
    assert len(fails) == 1, [(c.name, c.reason) for c in fails]
    assert fails[0].name == name, (fails[0].name, fails[0].reason)
    return fails[0]


@pytest.mark.parametrize("version", [2, 3])
def test_our_fmus_pass(fmus, version):
    rep = validate(fmus[version])
    assert rep.ok, [(c.name, c.reason) for c in failed(rep)]
    assert "hybrid" in rep.methods and "ILC (u_ff)" in rep.methods
    assert rep.behaviour["sample_time"] == 1e-4
    assert 0.0015 < rep.behaviour["measured_noise_rms"] < 0.0025
    assert 50 < rep.behaviour["bandwidth_hz"] < 300


def test_vendor_fmu_passes_with_the_map_and_its_snippet_runs(in_tmp):
    from reflearn.fmi.build import fmu_path
    vendor = fmu_path("VendorStage", 2)
    assert not validate(vendor).ok                      # our names are not theirs
    proc = subprocess.run([sys.executable, "-m", "reflearn.cli", "validate", str(vendor), "--map", "x_r=setpoint",
                           "--map", "x=position", "--map", "u_ff=voltage_offset", "--json"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout
    report = json.loads(proc.stdout)
    assert report["driveable"]
    (in_tmp / "vendor.toml").write_text(report["snippet"])
    run = subprocess.run([sys.executable, "-m", "reflearn.cli", "run", "vendor.toml", "--quiet", "--set",
                          "trajectory.duration=0.3", "--set", "run.iterations=2"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    metrics = json.loads(next((in_tmp / "results").glob("*/metrics.json")).read_text())
    assert set(metrics["methods"]) == {"Combined", "Online-RBFNN"}      # the combined method, its model identified
    assert metrics["methods"]["Combined"]["convergence"]["q_chosen"] == "auto"


def test_missing_output(fmus, tmp_path):
    fmu = edited(fmus[2], tmp_path / "m.fmu", [('name="x" valueReference', 'name="xx" valueReference')])
    assert "no variable 'x'" in the_failure(validate(fmu), "signal x").reason


def test_input_declared_as_parameter(fmus, tmp_path):
    fmu = edited(fmus[2], tmp_path / "p.fmu", [('name="x_r" valueReference="1" causality="input" variability="continuous"',
                                                'name="x_r" valueReference="1" causality="parameter" variability="tunable" initial="exact"')])
    assert "causality 'parameter'" in the_failure(validate(fmu), "signal x_r").reason


def test_unit_that_cannot_be_converted(fmus, tmp_path):
    fmu = edited(fmus[2], tmp_path / "u.fmu", [('Measured position (sensor gain, noise, quantisation)"><Real unit="um"',
                                                'Measured position (sensor gain, noise, quantisation)"><Real unit="V"')])
    c = the_failure(validate(fmu), "signal x")
    assert "cannot be converted to um" in c.reason and "--scale" in c.fix


@pytest.mark.parametrize("name,check,words", [
    ("Nan", "finite outputs", "NaN"),
    ("Segfault", "behaviour", "SIGSEGV"),
    ("Exit", "behaviour", "exit status 3"),
    ("Unstable", "stable loop", "unstable"),
    ("NonRepeatable", "repeatable", "differ"),
])
def test_faulty_behaviour(faulty, name, check, words):
    assert words in the_failure(validate(faulty[name], timeout=30), check).reason


def test_a_doStep_that_never_returns_is_time_limited(faulty):
    c = the_failure(validate(faulty["Hang"], timeout=15), "behaviour")
    assert "no answer within 15 s" in c.reason and "small step" in c.reason


def test_the_healthy_faulty_stage_passes(faulty):
    assert validate(faulty["Faulty"]).ok


def test_path_traversal_is_refused_before_extraction(fmus, tmp_path):
    fmu = edited(fmus[2], tmp_path / "evil.fmu", extra={"../evil.txt": b"gotcha"})
    assert "outside the extraction folder" in the_failure(validate(fmu), "archive").reason
    assert not (tmp_path / "evil.txt").exists() and not Path("/tmp/evil.txt").exists()


def test_malformed_model_description(fmus, tmp_path):
    fmu = edited(fmus[2], tmp_path / "x.fmu", [("</fmiModelDescription>", "</fmiModelDescripti")])
    assert "cannot be read" in the_failure(validate(fmu), "model description").reason


def test_no_binary_for_this_platform_offers_fmpy_compile(fmus, tmp_path):
    fmu = edited(fmus[2], tmp_path / "nb.fmu", drop="binaries/linux64/")
    c = the_failure(validate(fmu), "binary")
    assert "fmpy compile" in c.fix


def test_exit_codes(fmus, tmp_path):
    cli = [sys.executable, "-m", "reflearn.cli", "validate"]
    assert subprocess.run(cli + [str(fmus[3])], capture_output=True).returncode == 0
    assert subprocess.run(cli + [str(tmp_path / "none.fmu")], capture_output=True).returncode == 1
    assert subprocess.run(cli + [str(fmus[3]), "--map", "x_r"], capture_output=True).returncode == 2
    assert subprocess.run(cli, capture_output=True).returncode == 2


def test_validate_identify_predicts_which_learners_converge(fmus, tmp_path):
    """--identify: the loop x_r -> x (and u_ff -> x) identified in a child process, and |Q(1 - L G)| of every
    registered learner that has a prediction (registry.LearnerEntry.predict), with its defaults; on the
    bundled stage P-type ILC is predicted to diverge at the 2 kHz resonance (its late drift in Table 4), the
    RBFNN (with its robustness filter) and the model-based designs to converge, as the runs do
    (tests/test_baselines.py, tests/test_resonant_stage.py)."""
    from reflearn import registry
    proc = subprocess.run([sys.executable, "-m", "reflearn.cli", "validate", str(fmus[2]), "--identify", "--json"],
                          capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rep = json.loads(proc.stdout)
    check = next(c for c in rep["checks"] if c["name"] == "identification")
    assert check["status"] == "pass"
    ident = rep["identified"]
    assert 80 < ident["bandwidth_hz"] < 120 and ident["delay_samples"] == 1 and ident["parameters"] == {}
    verdicts = {label: p["predicted"] for label, p in ident["predicted"].items()}
    assert set(verdicts) == {n for n, e in registry.LEARNERS.items() if e.predict is not None}
    assert verdicts["ilc_reference"] == "diverges" and verdicts["rbfnn"] == "converges"
    assert verdicts["ilc_norm_optimal"] == "converges" and verdicts["ilc_filtered"] == "converges"
    assert verdicts["ilc_uff"] in ("converges", "diverges")      # the u_ff -> x channel was identified too
    assert "rbfnn: converges" in check["reason"]


def test_validate_scenario_identifies_the_loop_the_scenario_runs(fmus, tmp_path):
    """--scenario: the scenario's plant parameters (the stiffer servo, Ki = 3000) in the behaviour checks and the
    identification, and each of its methods predicted with its options: the RBFNN without its robustness
    filter diverges at the resonance (1.04 at about 1.83 kHz), with it converges."""
    scen = tmp_path / "stiff.toml"
    scen.write_text('[run]\nname = "stiff"\n[plant]\nfmu = "bundled:PiezoStage"\nparameters = { Ki = 3000.0 }\n'
                    '[[method]]\nname = "R"\nlearner = "rbfnn"\n'
                    '[[method]]\nname = "R0"\nlearner = "rbfnn"\nlearner_options = { q_cutoff = 0.0 }\n')
    proc = subprocess.run([sys.executable, "-m", "reflearn.cli", "validate", str(fmus[2]), "--identify", "--json",
                           "--scenario", str(scen)], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    ident = json.loads(proc.stdout)["identified"]
    assert ident["parameters"] == {"Ki": 3000.0}
    assert 1700 < ident["peak_hz"] < 1950 and ident["peak_db"] > 15 and ident["bandwidth_hz"] > 300
    p = ident["predicted"]
    assert p["method R"]["predicted"] == "converges" and p["method R"]["learner"] == "rbfnn"
    assert p["method R0"]["predicted"] == "diverges" and 1.01 < p["method R0"]["max_factor"] < 1.1
    assert 1700 < p["method R0"]["at_hz"] < 1950
