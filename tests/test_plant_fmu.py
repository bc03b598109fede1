"""The bundled PiezoStage FMUs, driven for real: FMI conformance, physics, semantics."""

from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from reflearn.fmi.archive import safe_extract
from reflearn.fmi.component import FmuComponent
from reflearn.metrics import tracking_metrics
from reflearn.trajectories import NurbsSpec, random_nurbs

from conftest import WIN64, fmi_names, fmpy_start_error, rebuilt_with_fmpy, win64_dll_dump

TS = 1e-4
QUIET = {"noise_rms": 0.0}


def run(fmu, x_r=None, n=None, u_ff=None, **params):
    comp = FmuComponent(fmu, parameters=params)
    inputs = {}
    if x_r is not None:
        inputs["x_r"] = np.asarray(x_r, float)
    if u_ff is not None:
        inputs["u_ff"] = np.asarray(u_ff, float)
    out = comp.simulate(inputs, n=n)
    comp.close()
    return out


@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_validate_and_simulate(fmus, version):
    assert validate_fmu(str(fmus[version])) == []
    result = simulate_fmu(str(fmus[version]), stop_time=0.05, output_interval=TS, start_values={"x_r": 10.0},
                          output=["x", "x_true", "u"])
    assert len(result) == 501
    assert abs(result["x_true"][-1] - 10.0) < 0.05


def test_fmi2_and_fmi3_agree(fmus):
    t, x_d = random_nurbs(NurbsSpec(seed=3, duration=0.5))
    a, b = run(fmus[2], x_d), run(fmus[3], x_d)
    assert np.array_equal(a["x"], b["x"])


def test_libcosim_matches_fmpy(fmus):
    from reflearn.fmi.libcosim import run_libcosim
    t, x_d = random_nurbs(NurbsSpec(seed=4, duration=0.3))
    ours = run(fmus[2], x_d)
    theirs = run_libcosim(fmus[2], {"x_r": x_d}, ["x", "u"], TS)
    assert np.max(np.abs(theirs["x"][1:] - ours["x"][1:])) < 1e-12
    assert np.max(np.abs(theirs["u"][1:] - ours["u"][1:])) < 1e-12


def test_step_response_integral_action_removes_static_error(fmus):
    n = 3000  # 0.3 s
    out = run(fmus[2], np.full(n, 20.0), **QUIET)
    assert abs(out["x_true"][-1] - 20.0) < 1e-3
    assert out["x_true"].max() < 20.0 * 1.2  # no wild overshoot
    # 1 sample of computation delay plus one sample of ZOH: nothing moves before t_2
    assert out["x_true"][1] == 0.0


def hysteresis_loop_width(fmus, **params):
    """Open loop (controller = none): a full-stroke 1 Hz sine of u_ff, relative loop width."""
    t = np.arange(int(2.0 / TS)) * TS
    u = 75 - 75 * np.cos(2 * np.pi * t)          # 0 .. 150 V, 1 Hz, two periods
    out = run(fmus[2], n=len(t), u_ff=u, controller=3, creep_ratio=0.0, **QUIET, **params)
    second = t >= 1.0                               # the second period, past the initial curve
    uu, xx = out["u"][second], out["x_true"][second]
    rising = np.gradient(uu) > 0
    grid = np.linspace(10, 140, 50)
    up = np.interp(grid, uu[rising], xx[rising])
    order = np.argsort(uu[~rising])
    down = np.interp(grid, uu[~rising][order], xx[~rising][order])
    return np.max(down - up) / (xx.max() - xx.min())


def test_hysteresis_loop_width_in_band(fmus):
    width = hysteresis_loop_width(fmus)
    assert 0.10 <= width <= 0.15, width
    assert hysteresis_loop_width(fmus, bw_Ad=0.0) < 1e-6   # switched off: no loop


def test_noise_rms_matches_parameter(fmus):
    n = 20000
    for rms in (0.002, 0.01):
        out = run(fmus[2], n=n, controller=3, noise_rms=rms)
        assert np.all(out["x_true"] == 0.0)
        assert abs(np.std(out["x"]) / rms - 1) < 0.03


def test_quantisation(fmus):
    out = run(fmus[2], np.full(500, 1.234), noise_rms=0.0, quant_step=0.01)
    q = out["x"] / 0.01
    assert np.allclose(q, np.round(q), atol=1e-9)


def test_default_pid_error_on_standard_trajectory_is_the_papers_order(fmus):
    t, x_d = random_nurbs(NurbsSpec(seed=1000, duration=2.0))
    m = tracking_metrics(run(fmus[2], x_d)["x"], x_d)
    assert 0.3 <= m["e_rms"] <= 0.7, m
    assert 1.0 <= m["e_max"] <= 2.0, m


def test_periodic_disturbance_and_input_d_move_the_stage(fmus):
    n = 4000
    base = run(fmus[2], np.full(n, 10.0), **QUIET)
    dist = run(fmus[2], np.full(n, 10.0), dist_amp=5.0, dist_freq=100.0, **QUIET)
    assert np.max(np.abs(dist["x_true"] - base["x_true"])[2000:]) > 0.01


def test_controllers_pd_and_ladrc_defaults_are_stable(fmus):
    t, x_d = random_nurbs(NurbsSpec(seed=1000, duration=2.0))
    pid = tracking_metrics(run(fmus[2], x_d)["x"], x_d)
    for controller in (1, 2):
        out = run(fmus[2], x_d, controller=controller)
        assert np.max(np.abs(out["x_true"])) < 70       # no limit cycle
        assert np.max(np.abs(np.diff(out["u"][-2000:]))) < 1.0
    # LADRC with the paper's (scaled) bandwidths tracks, worse than the PID (see the FMU docs)
    ladrc = tracking_metrics(run(fmus[2], x_d, controller=2)["x"], x_d)
    assert pid["e_rms"] < ladrc["e_rms"] < 5.0


def test_determinism_and_reset(fmus):
    t, x_d = random_nurbs(NurbsSpec(seed=5, duration=0.3))
    comp = FmuComponent(fmus[2])
    a = comp.simulate({"x_r": x_d})      # fresh instance
    b = comp.simulate({"x_r": x_d})      # after fmi2Reset
    comp.close()
    assert np.array_equal(a["x"], b["x"])
    c = run(fmus[2], x_d, noise_seed=2)
    assert not np.array_equal(a["x"], c["x"])


def _slave(fmu):
    md = read_model_description(str(fmu))
    d = safe_extract(fmu)
    s = FMU2Slave(guid=md.guid, unzipDirectory=str(d), modelIdentifier="PiezoStage", instanceName="t")
    vr = {v.name: v.valueReference for v in md.modelVariables}
    return s, vr


def test_plant_outputs_have_no_direct_feedthrough(fmus):
    """ModelStructure says x, x_true, u depend on no input: setting x_r must not move them before a doStep."""
    assert [u.dependencies for u in read_model_description(str(fmus[2])).outputs] == [[], [], []]
    s, vr = _slave(fmus[2])
    s.instantiate()
    s.setupExperiment(startTime=0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    s.doStep(0.0, 10 * TS)
    before = s.getReal([vr["x"], vr["u"]])
    s.setReal([vr["x_r"]], [50.0])
    assert s.getReal([vr["x"], vr["u"]]) == before
    s.doStep(10 * TS, TS)
    assert s.getReal([vr["u"]]) != before[1:]
    s.terminate()
    s.freeInstance()


def test_get_set_and_serialize_state_round_trip(fmus):
    s, vr = _slave(fmus[2])
    s.instantiate()
    s.setupExperiment(startTime=0)
    s.enterInitializationMode()
    s.exitInitializationMode()

    def steps(k0, n):
        out = []
        for k in range(k0, k0 + n):
            s.setReal([vr["x_r"]], [5.0 + np.sin(k / 50)])
            s.doStep(k * TS, TS)
            out.append(s.getReal([vr["x"]])[0])
        return out

    steps(0, 100)
    state = s.getFMUstate()
    blob = s.serializeFMUstate(state)
    first = steps(100, 200)
    s.setFMUstate(state)
    assert steps(100, 200) == first
    restored = s.deSerializeFMUstate(blob)
    s.setFMUstate(restored)
    assert steps(100, 200) == first
    s.freeFMUstate(state)
    s.freeFMUstate(restored)
    s.terminate()
    s.freeInstance()


def test_illegal_calls_return_errors_with_a_message(fmus):
    from fmpy.fmi1 import FMICallException
    s, vr = _slave(fmus[2])
    s.instantiate(loggingOn=True)
    s.setupExperiment(startTime=0)
    with pytest.raises(FMICallException):
        s.doStep(0.0, TS)                                  # before initialisation
    s.reset()
    s.setupExperiment(startTime=0)
    with pytest.raises(FMICallException):
        s.setReal([vr["noise_rms"]], [-1.0])               # out of range
    with pytest.raises(FMICallException):
        s.setReal([vr["x"]], [1.0])                        # an output
    s.reset()
    s.setupExperiment(startTime=0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    with pytest.raises(FMICallException):
        s.doStep(0.0, -TS)                                 # not > 0
    with pytest.raises(FMICallException):
        s.doStep(TS, TS)                                   # not where the FMU is
    with pytest.raises(FMICallException):
        s.setReal([vr["Ts"]], [2e-4])                      # fixed parameter after initialisation
    s.doStep(0.0, 10 * TS)                                 # any h > 0 is fine
    s.terminate()
    s.freeInstance()


def test_error_messages_reach_the_log(fmus, capfd):
    assert "noise_rms = -1 is outside its range" in fmpy_start_error(fmus[2], {"noise_rms": -1.0})


@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_compile_rebuild_gives_the_same_result(fmus, tmp_path, version):
    rebuilt = rebuilt_with_fmpy(fmus[version], tmp_path, f"rebuilt{version}")
    t, x_d = random_nurbs(NurbsSpec(seed=6, duration=0.3))
    assert np.array_equal(run(fmus[version], x_d)["x"], run(rebuilt, x_d)["x"])


@pytest.mark.parametrize("version,folder", WIN64)
def test_win64_binaries_export_the_fmi_functions(fmus, tmp_path, version, folder):
    dump = win64_dll_dump(fmus[version], folder, "PiezoStage", tmp_path)
    for name in fmi_names(version, ("Instantiate", "DoStep", "FreeInstance", "Reset")):
        assert name in dump, name

def test_every_real_variable_has_a_unit_and_the_vendor_stage_shows_metres_in_um(fmus):
    """A host shows what modelDescription says: every Real (Float64) variable of every bundled FMU has a unit
    (dimensionless ones "1"), and the VendorStage's positions in m carry the display unit um (factor 1e6)."""
    vendor = sorted(Path(fmus[2]).parent.glob("VendorStage_fmi*.fmu"))
    assert [p.name for p in vendor] == ["VendorStage_fmi2.fmu", "VendorStage_fmi3.fmu"]
    for path in sorted(Path(fmus[2]).parent.glob("*.fmu")):
        md = read_model_description(str(path))
        real = ("Real", "Float64")
        assert [v.name for v in md.modelVariables if v.type in real and not v.unit] == [], path.name
        if path.name.startswith("VendorStage"):
            shown = {u.name: {d.name: d.factor for d in u.displayUnits} for u in md.unitDefinitions}
            assert shown["m"] == {"um": 1e6}
            assert {v.name: v.displayUnit for v in md.modelVariables if v.unit == "m"} == {
                "setpoint": "um", "position": "um", "position_true": "um"}


def test_every_built_fmu_says_its_copyright_and_licence_and_a_build_date_only_when_asked(tmp_path, monkeypatch):
    """copyright and license on every modelDescription; generationDateAndTime from SOURCE_DATE_EPOCH (the
    reproducible-builds convention) and none without it, so that two builds of the same sources are the same bytes
    (the binaries compiled, the archive's dates fixed)."""
    import xml.etree.ElementTree as ET
    import zipfile
    from reflearn.fmi.build import FMU_SOURCE_DIR, build_folder
    folder = FMU_SOURCE_DIR / "Passthrough"
    first = build_folder(folder, tmp_path / "a")
    second = build_folder(folder, tmp_path / "b")
    for a, b in zip(first, second):
        assert a.read_bytes() == b.read_bytes(), a.name
        root = ET.fromstring(zipfile.ZipFile(a).read("modelDescription.xml"))
        assert root.get("copyright") and root.get("license", "").startswith("MIT")
        assert root.get("generationDateAndTime") is None
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1766534400")
    dated = build_folder(folder, tmp_path / "c")
    for path in dated:
        root = ET.fromstring(zipfile.ZipFile(path).read("modelDescription.xml"))
        assert root.get("generationDateAndTime") == "2025-12-24T00:00:00Z"
        assert validate_fmu(str(path)) == []


@pytest.mark.parametrize("entry,words", [('"um2" = { unit = "s", factor = 1e6 }', "is not a display unit of its unit"),
                                         ('"um2" = { unit = "um", factor = 0 }', "a finite non-zero number")])
def test_a_display_unit_of_another_unit_or_a_zero_factor_is_refused_by_the_build(tmp_path, entry, words):
    import shutil
    from reflearn.fmi.build import BuildError, build_folder
    folder = tmp_path / "FaultyStage"
    shutil.copytree(Path(__file__).parent / "broken_fmus" / "FaultyStage", folder)
    text = (folder / "model.toml").read_text().replace("[[variable]]", f"[display_units]\n{entry}\n\n[[variable]]", 1)
    (folder / "model.toml").write_text(text.replace('name = "x"\ncausality = "output"',
                                                    'name = "x"\ncausality = "output"\ndisplay_unit = "um2"'))
    with pytest.raises(BuildError, match=words):
        build_folder(folder, tmp_path / "out", (2,))


def test_fmi3_fmus_have_terminals_a_host_can_plug_together_and_an_icon(fmus):
    """terminalsAndIcons.xml of every FMI 3 FMU with [terminals]: valid against FMI 3's schema (fmpy's copy), its
    members variables of the FMU; the learner's `reference` terminal has the stage's member names (the
    VendorStage's setpoint is member x_r), so a host's plug connection wires them; icon.png a PNG."""
    import zipfile
    from lxml import etree
    import fmpy
    schema = etree.XMLSchema(etree.parse(str(Path(fmpy.__file__).parent / "schema" / "fmi3" /
                                             "fmi3TerminalsAndIcons.xsd")))
    members = {}
    for path in sorted(Path(fmus[3]).parent.glob("*_fmi3.fmu")):
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
            if "terminalsAndIcons/terminalsAndIcons.xml" not in names:
                continue
            doc = etree.fromstring(z.read("terminalsAndIcons/terminalsAndIcons.xml"))
            icon = z.read("terminalsAndIcons/icon.png")
        assert schema.validate(doc), (path.name, schema.error_log)
        assert icon.startswith(b"\x89PNG\r\n\x1a\n") and icon[16:24] == (64).to_bytes(4, "big") * 2
        variables = {v.name for v in read_model_description(str(path)).modelVariables}
        for t in doc.iter("Terminal"):
            pairs = {(m.get("memberName"), m.get("variableName")) for m in t.iter("TerminalMemberVariable")}
            assert {v for _, v in pairs} <= variables, (path.name, pairs)
            members[(path.name.split("_fmi")[0], t.get("name"))] = pairs
    assert members[("VendorStage", "reference")] == {("x_r", "setpoint"), ("u_ff", "voltage_offset")}
    for terminal in ("reference", "measurement"):
        assert {m for m, _ in members[("ReferenceLearner", terminal)]} == {m for m, _ in members[("PiezoStage", terminal)]}
    assert not any("terminalsAndIcons" in n for n in zipfile.ZipFile(fmus[2]).namelist())     # FMI 2 has none


@pytest.mark.parametrize("entry,words", [('reference = { members = ["x_q"], description = "d" }', "no variable 'x_q'"),
                                         ('reference = { members = ["x_r"] }', "no description"),
                                         ('reference = ["x_r"]', "expected { members")])
def test_a_terminal_of_unknown_variables_or_without_a_description_is_refused_by_the_build(tmp_path, entry, words):
    import shutil
    from reflearn.fmi.build import BuildError, build_folder
    folder = tmp_path / "FaultyStage"
    shutil.copytree(Path(__file__).parent / "broken_fmus" / "FaultyStage", folder)
    text = (folder / "model.toml").read_text().replace("[[variable]]", f"[terminals]\n{entry}\n\n[[variable]]", 1)
    (folder / "model.toml").write_text(text)
    with pytest.raises(BuildError, match=words):
        build_folder(folder, tmp_path / "out", (3,))
