"""reflearn export RUN --learner fmu and --system ssp|osp --learner: the run's learning method as
the C learner FMU, and that FMU in a loop with the plant FMU, run by libcosim (and fmpy's SSP
runner) with no reflearn code in the loop, against our master's iterations.

What holds, and why (measured, bundled PiezoStage, learner rbfnn from x_r = x_d):
- The loop is the master's loop: with a plant that has no memory across repetitions
  (bw_Ad = 0: no hysteresis, creep_ratio = 0, noise_rms = 0), libcosim's e_rms per
  repetition equals the master's to 7e-11, 2e-9, 5e-8, 1.3e-6 relative in repetitions 1..4
  (asserted: 1e-5): what is left is the closed loop's residual state at the end of a
  repetition (the trajectory ends at rest, the servo's integrator and the stage not exactly),
  which the master resets and the co-simulation carries on, about 1e-8 um.
- Repetition 1 is the master's iteration 1 (same noise seed, plant from rest): 2e-9 relative
  (sample 0 comes from the run's CSV with 12 digits).
- From repetition 2 the co-simulation's plant is not reset (time runs on) and its sensor
  noise is one stream instead of a fresh seed per iteration. The Bouc-Wen hysteresis state
  carried from one repetition into the next dominates: 0.5 s x 4 repetitions: +18 %, +16 %,
  +13 % in repetitions 2..4 (creep and noise alone, hysteresis off: +0.02 .. +0.14 %);
  2 s x 10 (the standard trajectory): +7.4, +6.9, +5.0 % in repetitions 2..4, then within
  2 % at the noise floor (last 1.02x the floor). So against a run that resets its plant, 1 %
  holds for repetition 1 and for a plant without memory, not per repetition for the hysteretic
  stage: exact for the memoryless plant, repetition 1 exact and repetitions 2.. within 25 %
  above and still converging for the default plant.
- A continuous run (run.reset = false, a return move between iterations) is the host loop: on
  the default stage every repetition agrees to 3e-9 relative.
"""
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from reflearn import scenario
from reflearn.cli import main
from reflearn.export import learner as lx, system as system_export
from reflearn.export.reference import ExportError
from reflearn.master import run_scenario
from reflearn.metrics import tracking_metrics
from reflearn.results import RunFolder
from conftest import assert_omsimulator_reads

SCENARIO = """
[run]
name = "s"
iterations = 4
out = "{out}"
[plant]
fmu = "bundled:PiezoStage"
parameters = {{ {params} }}
[trajectory]
kind = "nurbs"
seed = 1000
duration = 0.5
[[method]]
name = "PID"
iterations = 1
[[method]]
name = "Online-RBFNN"
generator = "identity"
learner = "rbfnn"
learner_options = {{ alpha = 880.0, K = 0.04 }}
"""
METHOD = "Online-RBFNN"
RETURN_SAMPLES = 300


def _run(root, out, params="", vendor=False, plant_step=None, learner="rbfnn", continuous=False):
    path = root / f"{out}.toml"
    text = SCENARIO.format(out=out, params=params).replace('learner = "rbfnn"', f'learner = "{learner}"')
    if continuous:      # one plant instance, a return move of RETURN_SAMPLES between iterations
        text = text.replace("\n[plant]\n", f"\nreset = false\nreturn_time = {RETURN_SAMPLES * 1e-4!r}\n[plant]\n")
    if vendor:      # the same stage in metres, with other names
        text = text.replace('fmu = "bundled:PiezoStage"', 'fmu = "bundled:VendorStage"').replace(
            "\n[trajectory]", '\n[plant.map]\nx_r = "setpoint"\nx = "position"\n[trajectory]')
    if plant_step is not None:
        text = text.replace("\n[plant]\n", f"\n[plant]\nstep = {plant_step!r}\n")
    if learner != "rbfnn":
        text = text.replace("learner_options = { alpha = 880.0, K = 0.04 }", "")
    path.write_text(text)
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(root)
        return run_scenario(scenario.load(str(path)), quiet=True).resolve()


@pytest.fixture(scope="module")
def run_dir(fmus, tmp_path_factory):
    """4 iterations of 0.5 s (5000 samples) on the default stage (noise, creep, hysteresis)."""
    return _run(tmp_path_factory.mktemp("run"), "r")


@pytest.fixture(scope="module")
def memoryless_run(fmus, tmp_path_factory):
    """The same on a stage with no memory across repetitions: no hysteresis, creep or noise."""
    return _run(tmp_path_factory.mktemp("run0"), "r0", "bw_Ad = 0.0, creep_ratio = 0.0, noise_rms = 0.0")


@pytest.fixture(scope="module")
def vendor_run(fmus, tmp_path_factory):
    """The memoryless run on the VendorStage variant (setpoint, position in m)."""
    return _run(tmp_path_factory.mktemp("runv"), "rv", "bw_Ad = 0.0, creep_ratio = 0.0, noise_rms = 0.0", vendor=True)


def _master_e_rms(run_dir, method=METHOD):
    return [i["e_rms"] for i in json.loads((run_dir / "metrics.json").read_text())["methods"][method]["iterations"]]


def _cosim_e_rms(ex, run_dir, plant_x="x", per_um=1.0, method=METHOD, gap=0):
    """Step a libcosim execution of the learning system through the run's iterations (each followed by `gap`
    samples, the learner FMU's return move); e_rms per repetition from the plant's x (sample 0, not
    observable before the first step, from the run), and the learner's own e_rms_last at each repetition's end."""
    from libcosimpy.CosimObserver import CosimObserver
    ip, il = ex.slave_index_from_instance_name("plant"), ex.slave_index_from_instance_name("learner")
    vq = {v.name.decode(): v.reference for v in ex.slave_variables(ip)}
    vl = {v.name.decode(): v.reference for v in ex.slave_variables(il)}
    obs = CosimObserver.create_last_value()
    ex.add_observer(observer=obs)
    sig = RunFolder(run_dir).read_iteration(method, 1)
    P, N = len(sig["x_d"]), len(_master_e_rms(run_dir, method))
    C = P + gap
    x = np.full(C * N + 1, np.nan)
    own = []
    for k in range(C * N):
        assert ex.step(), f"libcosim step {k} failed"
        x[k + 1] = obs.last_real_values(ip, [vq[plant_x]])[0] / per_um
        if (k + 1) % C == P % C:      # the last sample of a repetition
            own.append(obs.last_real_values(il, [vl["e_rms_last"]])[0] / per_um)
    x[0] = sig["x"][0]
    ours = [tracking_metrics(x[j * C:j * C + P], sig["x_d"])["e_rms"] for j in range(N)]
    return np.array(ours), np.array(own)


def _libcosim_ssp(ssp):
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    log_output_level(CosimLogLevel.ERROR)
    return CosimExecution.from_ssp_file(str(ssp))


@pytest.mark.parametrize("version", [2, 3])
def test_learner_fmu_carries_the_task_the_start_and_the_settings(run_dir, in_tmp, version):
    path = lx.export_learner(run_dir, in_tmp / f"l{version}.fmu", fmi_version=version)
    assert validate_fmu(str(path)) == []
    sig = RunFolder(run_dir).read_iteration(METHOD, 1)
    with zipfile.ZipFile(path) as z:
        x_d = np.genfromtxt(z.open("resources/x_d.csv"), delimiter=",", names=True)
        x_init = np.genfromtxt(z.open("resources/x_init.csv"), delimiter=",", names=True)
    assert np.array_equal(x_d["x_d"], sig["x_d"]) and np.array_equal(x_init["x_init"], sig["x_r"])
    md = read_model_description(str(path))
    start = {v.name: v.start for v in md.modelVariables}
    P = len(sig["x_d"])
    assert float(start["Ts"]) == 1e-4 and int(start["period"]) == P and int(start["method"]) == 0
    assert float(start["alpha"]) == 880.0 and float(start["K"]) == 0.04 and int(start["gap"]) == 0
    assert {v.name: v.unit for v in md.modelVariables if v.name in ("x", "x_r")} == {"x": "um", "x_r": "um"}
    assert float(md.defaultExperiment.stepSize) == 1e-4
    assert float(md.defaultExperiment.stopTime) == pytest.approx(4 * P * 1e-4)


def test_learner_parameters_from_the_scenarios_learner():
    M = lambda **fields: scenario.MethodSpec(**fields)  # noqa: E731 - a [[method]] as resolved
    rb = lx.learner_parameters(M(**{"name": "a", "learner": "rbfnn", "learner_options": {"Q": None, "nodes": 5}}), 1e-4, 10)
    assert rb == {"Ts": 1e-4, "period": 10, "gap": 0, "scale": 1.0, "method": 0, "Q": 0.0, "nodes": 5}
    ilc = lx.learner_parameters(M(**{"name": "b", "learner": "ilc_reference",
                                 "learner_options": {"gain": 0.5, "lead": 3, "q_cutoff": 500.0}}), 1e-4, 10)
    assert ilc["method"] == 1 and (ilc["ilc_gain"], ilc["ilc_lead"], ilc["ilc_q_cutoff"]) == (0.5, 3, 500.0)
    assert lx.learner_parameters(M(**{"name": "c", "learner": "fmu",
                                  "learner_options": {"method": "ilc_u_ff"}}), 1e-4, 10)["method"] == 2
    with pytest.raises(ExportError, match="learner option 'bogus'"):
        lx.learner_parameters(M(**{"name": "d", "learner": "rbfnn", "learner_options": {"bogus": 1}}), 1e-4, 10)
    with pytest.raises(ExportError, match="has learner 'none'"):
        lx.learner_parameters(M(**{"name": "e", "learner": "none"}), 1e-4, 10)


def test_a_method_without_learner_is_refused(run_dir, in_tmp):
    with pytest.raises(ExportError, match="method 'PID' has no online learner"):
        lx.export_learner(run_dir, in_tmp / "x.fmu", method="PID")


def test_ssp_learning_system_is_well_formed(run_dir, in_tmp):
    from fmpy.ssp.ssd import read_ssd
    ssp = system_export.export_learning_system(run_dir, "ssp", in_tmp / "learning.ssp")
    with zipfile.ZipFile(ssp) as z:
        assert set(z.namelist()) == {"SystemStructure.ssd", "resources/ReferenceLearner.fmu",
                                     "resources/PiezoStage.fmu"}
        ssd_text = z.read("SystemStructure.ssd").decode()
    ssd = read_ssd(str(ssp))     # validates against the SSP 1.0 schema
    links = {(c.startElement, c.startConnector, c.endElement, c.endConnector) for c in ssd.system.connections}
    assert links == {("learner", "x_r", "plant", "x_r"), ("learner", "u_ff", "plant", "u_ff"),
                     ("plant", "x", "learner", "x")}
    assert [(p.name, p.value) for p in system_export.ssp_parameter_set(ssp).parameters] == [("plant.noise_seed", "1")]
    assert_omsimulator_reads(ssd_text, 1e-4, provenance=False)


def test_libcosim_loop_equals_the_master_on_a_memoryless_plant(memoryless_run, in_tmp):
    ssp = system_export.export_learning_system(memoryless_run, "ssp", in_tmp / "learning.ssp")
    ours, own = _cosim_e_rms(_libcosim_ssp(ssp), memoryless_run)
    master = np.array(_master_e_rms(memoryless_run))
    assert np.all(np.abs(ours / master - 1) < 1e-5), (ours, master)     # measured: 7e-11 .. 1.3e-6
    assert np.all(np.abs(own / ours - 1) < 1e-9)          # the FMU's own e_rms_last says the same


def test_libcosim_loop_on_the_default_stage(run_dir, in_tmp):
    """Repetition 1 exact; then the hysteresis carried over (no reset) costs 10-20 % at 0.5 s."""
    ssp = system_export.export_learning_system(run_dir, "ssp", in_tmp / "learning.ssp")
    ours, own = _cosim_e_rms(_libcosim_ssp(ssp), run_dir)
    master = np.array(_master_e_rms(run_dir))
    rel = ours / master - 1
    assert abs(rel[0]) < 1e-7          # measured 2e-9: sample 0 from the run's CSV (12 digits)
    assert np.all(rel[1:] > -0.05) and np.all(rel[1:] < 0.25), rel
    assert np.all(np.diff(ours) < 0) and ours[-1] < 0.02 * ours[0]     # still learns as fast
    assert np.all(np.abs(own / ours - 1) < 1e-6)


@pytest.fixture(scope="module")
def continuous_run(fmus, tmp_path_factory):
    """The default stage (noise, creep, hysteresis) never reset, as the host loop runs it (run.reset = false)."""
    return _run(tmp_path_factory.mktemp("runc"), "rc", continuous=True)


@pytest.mark.parametrize("kind", ["ssp", "osp"])
def test_a_continuous_run_is_the_host_loop_per_repetition(continuous_run, in_tmp, kind):
    """A continuous run in our master and libcosim's loop of the exported learner FMU and plant FMU agree per
    repetition on the hysteretic, noisy stage: the same return move (the learner FMU's gap), the same carried
    state, the same noise stream. Measured: within 3e-9 relative (1 % was asked); asserted 1e-6."""
    from libcosimpy.CosimExecution import CosimExecution
    out = in_tmp / ("learning.ssp" if kind == "ssp" else "osp")
    path = system_export.export_learning_system(continuous_run, kind, out)
    ex = _libcosim_ssp(path) if kind == "ssp" else CosimExecution.from_osp_config_file(str(path.parent))
    ours, own = _cosim_e_rms(ex, continuous_run, gap=RETURN_SAMPLES)
    master = np.array(_master_e_rms(continuous_run))
    assert np.all(np.abs(ours / master - 1) < 1e-6), (ours, master)
    assert np.all(np.abs(own / ours - 1) < 1e-6)
    assert master[-1] < 0.05 * master[0]


def test_osp_learning_system_runs_like_the_ssp(memoryless_run, in_tmp):
    from libcosimpy.CosimExecution import CosimExecution
    xml = system_export.export_learning_system(memoryless_run, "osp", in_tmp / "osp")
    assert (xml.parent / "ReferenceLearner.fmu").exists() and (xml.parent / "PiezoStage.fmu").exists()
    ours, _ = _cosim_e_rms(CosimExecution.from_osp_config_file(str(xml.parent)), memoryless_run)
    assert np.all(np.abs(ours / np.array(_master_e_rms(memoryless_run)) - 1) < 1e-5)


def test_fmpy_ssp_runs_the_loop_one_step_late(memoryless_run, in_tmp):
    """fmpy.ssp.simulate_ssp: no DefaultExperiment (stop time and step must be given), no
    parameter bindings (ssp_parameter_set), no LinearTransformation or unit conversion, and
    every connector starts at 0 and is copied after each step: the learner records x = 0 as
    the first repetition's sample 0 and the plant sees x_r = 0 during the first step."""
    from fmpy.ssp.simulation import simulate_ssp
    ssp = system_export.export_learning_system(memoryless_run, "ssp", in_tmp / "learning.ssp")
    sig = RunFolder(memoryless_run).read_iteration(METHOD, 1)
    P = len(sig["x_d"])
    res = simulate_ssp(str(ssp), stop_time=4 * P * 1e-4 - 0.5e-4, step_size=1e-4,
                       parameter_set=system_export.ssp_parameter_set(ssp))
    x = np.concatenate([[sig["x"][0]], res["plant.x"]])[: 4 * P]
    ours = np.array([tracking_metrics(x[j * P:(j + 1) * P], sig["x_d"])["e_rms"] for j in range(4)])
    master = np.array(_master_e_rms(memoryless_run))
    assert np.all(np.abs(ours / master - 1) < 0.01), (ours, master)


def test_cli_exports_the_learner_and_the_learning_system(run_dir, in_tmp, capsys):
    assert main(["export", str(run_dir), "--learner", "fmu", "--fmi-version", "3", "--out", "l.fmu"]) == 0
    assert "Online-RBFNN: learner from iteration 1" in capsys.readouterr().out
    assert read_model_description("l.fmu").fmiVersion == "3.0"
    assert main(["export", str(run_dir), "--system", "ssp", "--learner", "--out", "s.ssp"]) == 0
    assert zipfile.is_zipfile("s.ssp")
    assert main(["export", str(run_dir), "--learner", "--method", "PID"]) == 1
    assert "has no online learner" in capsys.readouterr().err
    assert main(["export", str(run_dir), "--learner", "--reference", "csv"]) == 2


def test_a_stage_in_metres_needs_no_unit_conversion_in_the_loop(vendor_run, in_tmp):
    """VendorStage (m): the exported learner works in the stage's unit (scale = 1e6 um/m, tables
    in m), so the SSP has no LinearTransformation, which fmpy ignores: libcosim and fmpy run it
    as they run the stage in um."""
    from fmpy.ssp.simulation import simulate_ssp
    ssp = system_export.export_learning_system(vendor_run, "ssp", in_tmp / "learning.ssp")
    with zipfile.ZipFile(ssp) as z:
        ssd = z.read("SystemStructure.ssd").decode()
        with zipfile.ZipFile(__import__("io").BytesIO(z.read("resources/ReferenceLearner.fmu"))) as lz:
            table = lz.read("resources/x_d.csv").decode().splitlines()
            md = lz.read("modelDescription.xml").decode()
    assert "LinearTransformation" not in ssd
    assert 'name="scale"' in md and "1000000.0" in md
    sig = RunFolder(vendor_run).read_iteration(METHOD, 1)
    assert abs(float(table[1].split(",")[1]) - sig["x_d"][0] * 1e-6) < 1e-15        # the task in metres
    ours, own = _cosim_e_rms(_libcosim_ssp(ssp), vendor_run, "position", 1e-6)
    master = np.array(_master_e_rms(vendor_run))
    assert np.all(np.abs(ours / master - 1) < 1e-5), (ours, master)
    assert np.all(np.abs(own / ours - 1) < 1e-9)
    P = len(sig["x_d"])
    res = simulate_ssp(str(ssp), stop_time=4 * P * 1e-4 - 0.5e-4, step_size=1e-4,
                       parameter_set=system_export.ssp_parameter_set(ssp))
    x = np.concatenate([[sig["x"][0]], res["plant.position"] * 1e6])[: 4 * P]
    fm = np.array([tracking_metrics(x[j * P:(j + 1) * P], sig["x_d"])["e_rms"] for j in range(4)])
    assert np.all(np.abs(fm / master - 1) < 0.01), (fm, master)


def test_hybrid_as_one_component_under_libcosim(small_model, in_tmp):
    """Hybrid: the exported learner starts from the DNN's x_r_off (the run's iteration 1), and
    libcosim's first repetition is the master's iteration 1. After it the hysteresis carried
    over (no reset) costs more than for the online method, since the error left is small:
    measured 1 s x 3 with the small test DNN: 2.4x and 1.9x the master's e_rms in repetitions
    2 and 3, still falling (the standard 2 s x 10 run: see docs/other-hosts.md)."""
    from conftest import SMALL_DNN
    _, _, model_dir, _ = small_model
    path = in_tmp / "h.toml"
    path.write_text(SMALL_DNN.format(iters=3) + f"[[method]]\nname='{METHOD}'\ngenerator='dnn'\nmodel='{model_dir}'\n"
                    "learner='rbfnn'\n")
    root = run_scenario(scenario.load(str(path)), quiet=True).resolve()
    fmu = lx.export_learner(root, in_tmp / "hybrid.fmu")
    sig = RunFolder(root).read_iteration(METHOD, 1)
    with zipfile.ZipFile(fmu) as z:
        rows = z.read("resources/x_init.csv").decode().splitlines()[1:]
    x_init = np.array([float(r.split(",")[1]) for r in rows])
    assert np.max(np.abs(x_init - sig["x_r"])) < 1e-9 and np.max(np.abs(x_init - sig["x_d"])) > 0.05
    ssp = system_export.export_learning_system(root, "ssp", in_tmp / "hybrid.ssp")
    ours, _ = _cosim_e_rms(_libcosim_ssp(ssp), root)
    master = np.array(_master_e_rms(root))
    assert abs(ours[0] / master[0] - 1) < 1e-6      # measured 1.3e-7: the 12-digit CSV of x_r_off and x(0)
    assert np.all(np.diff(ours) < 0) and ours[-1] < 0.2 * ours[0], (ours, master)
    assert np.all(ours[1:] / master[1:] < 4), (ours, master)


@pytest.fixture(scope="module")
def vendor_20khz_run(fmus, tmp_path_factory):
    """P-type ILC on the memoryless VendorStage (m) with its servo at 20 kHz: nothing of it is the templates'
    compiled default (Ts = 1e-4 s, the RBFNN, the plant's hysteresis and noise), so a host that ran the compiled
    values would not run the master's loop."""
    return _run(tmp_path_factory.mktemp("run20"), "r20", "bw_Ad = 0.0, creep_ratio = 0.0, noise_rms = 0.0, "
                "Ts = 5e-5", vendor=True, plant_step=5e-5, learner="ilc_reference")


def _instantiated(path):
    """An fmpy slave of `path` instantiated and in initialization mode, nothing set; its variables by name."""
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave
    md = read_model_description(str(path))
    cls = FMU2Slave if md.fmiVersion.startswith("2") else FMU3Slave
    fmu = cls(guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName="host")
    fmu.instantiate()
    fmu.enterInitializationMode()
    return fmu, md, {v.name: v for v in md.modelVariables}


def _value(fmu, md, v):
    real = v.type in ("Real", "Float64")
    if md.fmiVersion.startswith("2"):
        return (fmu.getReal if real else fmu.getInteger)([v.valueReference])[0]
    return (fmu.getFloat64 if real else fmu.getInt32)([v.valueReference])[0]


@pytest.mark.parametrize("version", [2, 3])
def test_an_exported_learner_runs_its_own_start_values_with_nothing_set(vendor_20khz_run, in_tmp, version):
    """What modelDescription.xml says is what the binary runs (resources/start_values.txt, applied at
    instantiation and reset); a value the host sets still wins."""
    path = lx.export_learner(vendor_20khz_run, in_tmp / f"l{version}.fmu", fmi_version=version)
    fmu, md, var = _instantiated(path)
    params = [v for v in md.modelVariables if v.causality == "parameter" and v.type != "String"]
    ran = {v.name: _value(fmu, md, v) for v in params}
    assert ran == {v.name: float(v.start) if v.type in ("Real", "Float64") else int(v.start) for v in params}
    assert ran["Ts"] == 5e-5 and ran["period"] == 10000 and ran["method"] == 1       # not 1e-4 s, 0, the RBFNN
    fmu.reset()
    (fmu.setReal if version == 2 else fmu.setFloat64)([var["gain"].valueReference], [0.5])
    fmu.enterInitializationMode()
    assert _value(fmu, md, var["gain"]) == 0.5 and _value(fmu, md, var["Ts"]) == 5e-5
    fmu.exitInitializationMode()
    fmu.terminate()
    fmu.freeInstance()


def test_a_bad_start_values_file_fails_instantiation_naming_its_line(vendor_20khz_run, in_tmp):
    from fmpy import simulate_fmu
    from reflearn.fmi.build import repack
    good = lx.export_learner(vendor_20khz_run, in_tmp / "l.fmu")
    bad = repack(good, in_tmp / "bad.fmu", {"start_values.txt": b"Ts\t5e-05\nperiod\tmany\n"})
    messages = []
    with pytest.raises(Exception, match="nstantiate"):
        simulate_fmu(str(bad), stop_time=1e-3, logger=lambda *args: messages.append(args[-1].decode()))
    assert any("start_values.txt line 2: period = 'many' is not a number" in m for m in messages), messages


def test_the_20khz_stage_in_metres_learns_in_libcosim_and_fmpy_with_nothing_set(vendor_20khz_run, in_tmp):
    """Issue 30's must-show: the VendorStage at 20 kHz, its P-type ILC exported as --system ssp and osp
    --learner, run by libcosim and by fmpy's simulate_ssp with no parameter set by hand, gives the master's ILC
    figures (before the binaries applied their start values: libcosim stopped at the learner's x_d.csv, rows at
    5e-05 s against its compiled 1e-4)."""
    method = "Online-RBFNN"      # the method's name in SCENARIO; its learner here is ilc_reference
    master = np.array(_master_e_rms(vendor_20khz_run, method))
    assert master[-1] < master[0] / 3           # the ILC learns on this stage
    ours, fm = _metres_20khz_hosts(vendor_20khz_run, method, in_tmp)
    assert all(np.all(np.abs(o / master - 1) < 1e-5) for o in ours), (ours, master)
    assert np.all(np.abs(fm / master - 1) < 0.01), (fm, master)


def _metres_20khz_hosts(run_dir, method, tmp):
    """The run's learning system (a stage in metres, 20 kHz) exported as --system ssp and osp --learner and run
    with nothing set by hand: libcosim's e_rms per repetition for each ([ssp, osp]), and fmpy's simulate_ssp's
    for the SSP (no parameter_set; its results one step late)."""
    from fmpy.ssp.simulation import simulate_ssp
    from libcosimpy.CosimExecution import CosimExecution
    ssp = system_export.export_learning_system(run_dir, "ssp", tmp / "learning.ssp")
    osp = system_export.export_learning_system(run_dir, "osp", tmp / "osp")
    ours = [_cosim_e_rms(ex, run_dir, "position", 1e-6, method)[0]
            for ex in (_libcosim_ssp(ssp), CosimExecution.from_osp_config_file(str(osp.parent)))]
    sig = RunFolder(run_dir).read_iteration(method, 1)
    P, step, n = len(sig["x_d"]), 5e-5, len(_master_e_rms(run_dir, method))
    res = simulate_ssp(str(ssp), stop_time=n * P * step - step / 2, step_size=step)
    x = np.concatenate([[sig["x"][0]], res["plant.position"] * 1e6])[: n * P]
    return ours, np.array([tracking_metrics(x[j * P:(j + 1) * P], sig["x_d"])["e_rms"] for j in range(n)])


def test_an_export_gives_the_same_bytes_again(run_dir, in_tmp):
    """The learner FMU and the learning SSP made twice (a second apart: no export time in them, mode 0644)."""
    import time
    first = [lx.export_learner(run_dir, in_tmp / "a.fmu").read_bytes(),
             system_export.export_learning_system(run_dir, "ssp", in_tmp / "a.ssp").read_bytes()]
    time.sleep(1.1)
    again = [lx.export_learner(run_dir, in_tmp / "b.fmu").read_bytes(),
             system_export.export_learning_system(run_dir, "ssp", in_tmp / "b.ssp").read_bytes()]
    assert again == first
    with zipfile.ZipFile(in_tmp / "a.fmu") as z:
        modes = {i.filename: i.external_attr >> 16 for i in z.infolist() if i.filename.startswith("resources/")}
    assert modes and all(m == 0o644 for m in modes.values()), modes


def test_a_learner_exported_in_the_plants_units_learns_in_a_host_loop_in_metres(vendor_20khz_run, in_tmp, capsys):
    """`--learner fmu --plant-units` (issue 30, part 2): the learner in metres beside the stage in metres at
    20 kHz, both loaded in fmpy with nothing set, stepped by a host loop written as a user would: the master's
    figures. In um with `scale = 1e6` set in the host it would read its um tables as metres."""
    from fmpy.fmi2 import FMU2Slave
    from fmpy import extract
    method = "Online-RBFNN"
    assert main(["export", str(vendor_20khz_run), "--learner", "fmu", "--plant-units", "--out", "l.fmu"]) == 0
    kept = system_export.load_reference(vendor_20khz_run, 1, method)
    plant = system_export.plant_with_start_values(system_export.plant_wiring(kept).plant_path, kept.parameters,
                                                  in_tmp / "plant.fmu")
    slaves = []
    for path in (in_tmp / "l.fmu", plant):
        md = read_model_description(str(path))
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)),
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName=path.stem)
        fmu.instantiate()
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        slaves.append((fmu, {v.name: v for v in md.modelVariables}, md))
    (learner, lv, lmd), (stage, sv, _) = slaves
    assert lv["x_r"].unit == "m" and float(lv["scale"].start) == 1e6
    h = float(lmd.defaultExperiment.stepSize)
    sig = RunFolder(vendor_20khz_run).read_iteration(method, 1)
    master = np.array(_master_e_rms(vendor_20khz_run, method))
    P, x = len(sig["x_d"]), []
    for k in range(P * len(master)):
        stage.setReal([sv["setpoint"].valueReference], learner.getReal([lv["x_r"].valueReference]))
        position = stage.getReal([sv["position"].valueReference])
        x.append(position[0] * 1e6)
        learner.setReal([lv["x"].valueReference], position)
        learner.doStep(k * h, h)
        stage.doStep(k * h, h)
    ours = np.array([tracking_metrics(np.array(x[j * P:(j + 1) * P]), sig["x_d"])["e_rms"] for j in range(len(master))])
    assert h == 5e-5 and np.all(np.abs(ours / master - 1) < 1e-6), (ours, master)
    assert main(["export", str(vendor_20khz_run), "--learner", "--system", "ssp", "--plant-units"]) == 2
    assert "--plant-units is for --learner fmu alone" in capsys.readouterr().err


def test_plant_units_on_a_stage_in_um_is_refused_naming_its_variables(run_dir, in_tmp):
    with pytest.raises(ExportError, match=r"PiezoStage.*x_r \(x_r, um\) and x \(x, um\).*in um"):
        lx.export_learner(run_dir, in_tmp / "l.fmu", plant_units=True)


@pytest.fixture(scope="module")
def hosts_20khz_run(fmus, tmp_path_factory):
    """scenarios/hosts_20khz.toml shortened: the hybrid job on the VendorStage (m, hysteresis, creep, noise) with its
    servo at 20 kHz, never reset."""
    root = tmp_path_factory.mktemp("hosts")
    path = Path(__file__).resolve().parents[1] / "scenarios" / "hosts_20khz.toml"
    over = [f'run.out="{root / "run"}"', "trajectory.duration=0.3", "dnn.epochs=5", "dnn.train_duration=1.0",
            "dnn.train_seeds=[1, 2]"]
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(root)
        return run_scenario(scenario.load(str(path), over), file=str(path), quiet=True).resolve()


def test_the_20khz_hybrid_in_metres_learns_to_the_floor_in_libcosim_and_fmpy(hosts_20khz_run, in_tmp):
    """The hybrid run of the stage in metres at 20 kHz exported as --system ssp and osp --learner: libcosim's loop
    (nothing set by hand) is the master's per repetition; fmpy's simulate_ssp (no parameter_set; its connectors
    start at 0 and its results come one step late) reaches 2x the noise floor by repetition 10 as the master does."""
    method = "Hybrid"
    metrics = json.loads((hosts_20khz_run / "metrics.json").read_text())
    master, floor = np.array(_master_e_rms(hosts_20khz_run, method)), metrics["noise_floor_rms"]
    assert len(master) == 10 and master[-1] < 2 * floor < master[0]
    ours, fm = _metres_20khz_hosts(hosts_20khz_run, method, in_tmp)
    assert all(np.all(np.abs(o / master - 1) < 1e-6) for o in ours), (ours, master)
    assert fm[-1] < 2 * floor and np.all(np.abs(fm / master - 1) < 0.01), (fm, master)     # measured: 0.2 %
