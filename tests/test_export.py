"""reflearn export: a real short run's learned reference as CSV, .mat and player FMU, replayed
into the real plant FMU under our master, fmpy and libcosim, and the composed system as SSP / OSP."""
import json
import shutil
import subprocess
import zipfile

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.validation import validate_fmu

from reflearn import scenario
from reflearn.results import read_signals
from reflearn.export import reference as export, system as system_export
from reflearn.fmi import build as fmubuild
from reflearn.fmi.component import FmuComponent
from reflearn.master import run_scenario
from reflearn.metrics import tracking_metrics
from reflearn.results import RunFolder
from conftest import assert_omsimulator_reads, libcosim_observe

REPO = fmubuild.REPO_ROOT


@pytest.fixture(scope="module")
def run_dir(fmus, tmp_path_factory):
    """A finished 3-iteration online run over 0.3 s (3000 samples), written as run.out = "r"."""
    root = tmp_path_factory.mktemp("run")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(root)
        resolved = scenario.load(str(REPO / "scenarios/online.toml"),
                                 ['run.out="r"', "run.iterations=3", "trajectory.duration=0.3"])
        return run_scenario(resolved, quiet=True).resolve()


@pytest.fixture(scope="module")
def kept(run_dir):
    return export.load_reference(run_dir)


def kept_iteration(run_dir, kept):
    return RunFolder(run_dir).read_iteration(kept.method, kept.iteration)


def test_kept_reference_is_the_runs_best(run_dir, kept):
    metrics = json.loads((run_dir / "metrics.json").read_text())
    best = min((e["iterations"][e["final_iteration"] - 1]["e_rms"], n) for n, e in metrics["methods"].items())
    assert kept.method == best[1] == "Online-RBFNN"
    assert kept.iteration == metrics["methods"][kept.method]["final_iteration"] == 3
    assert kept.parameters == {"noise_seed": 3}            # base seed 1 + iteration 3 - 1
    sig = kept_iteration(run_dir, kept)
    assert np.array_equal(kept.x_r, sig["x_r"]) and np.array_equal(kept.t, sig["time"])


def test_csv_round_trips_exactly(run_dir, kept, in_tmp):
    path = export.export_reference(run_dir, "csv", in_tmp / "ref.csv")
    lines = path.read_text().splitlines()
    assert lines[0] == "time,x_r,u_ff,x_d"         # x_d: the task, so that the file is a transfer source
    meta = json.loads(path.with_name(path.name + ".json").read_text())
    assert meta["units"] == {"time": "s", "x_r": "um", "u_ff": "V", "x_d": "um"} and meta["iteration"] == kept.iteration
    back = read_signals(path)       # what load_reference reads
    from fmpy.util import read_csv as fmpy_read_csv
    theirs = fmpy_read_csv(str(path))
    for c in ("time", "x_r", "u_ff", "x_d"):
        assert np.array_equal(back[c], getattr(kept, "t" if c == "time" else c)), c
        assert np.array_equal(theirs[c], back[c]), c


def test_csv_drives_the_plant_under_fmpy(run_dir, kept, fmus, in_tmp):
    """The column names are the plant's inputs: the table is an fmpy input as it stands."""
    path = export.export_reference(run_dir, "csv", in_tmp / "ref.csv")
    table = np.genfromtxt(path, delimiter=",", names=True)
    res = simulate_fmu(str(fmus[2]), input=table, start_values=kept.parameters, output=["x"],
                       stop_time=float(kept.t[-1]), output_interval=kept.step)
    assert len(res) == len(kept.t)
    _check_replay(res["x"], run_dir, kept)


def test_mat_round_trips_exactly_with_units(run_dir, kept, in_tmp):
    from scipy.io import loadmat
    path = export.export_reference(run_dir, "mat", in_tmp / "ref.mat", iteration=2)
    m = loadmat(path, squeeze_me=True)
    two = export.load_reference(run_dir, iteration=2)
    assert np.array_equal(m["time"], two.t) and np.array_equal(m["x_r"], two.x_r) and np.array_equal(m["u_ff"], two.u_ff)
    assert np.array_equal(m["reference"], np.column_stack([two.t, two.x_r, two.u_ff]))
    assert m["Ts"] == kept.step
    units = m["units"]
    assert (str(units["time"]), str(units["x_r"]), str(units["u_ff"])) == ("s", "um", "V")
    assert int(m["info"]["iteration"]) == 2 and str(m["info"]["method"]) == kept.method


@pytest.mark.parametrize("version", [2, 3])
def test_player_fmu_validates_and_plays_the_table(run_dir, kept, in_tmp, version):
    path = export.export_reference(run_dir, "fmu", in_tmp / f"player{version}.fmu", fmi_version=version)
    assert validate_fmu(str(path)) == []
    with zipfile.ZipFile(path) as z:
        assert "resources/reference.csv" in z.namelist()
    # our master: output sample k (at t_k) is row k
    comp = FmuComponent(path, inputs=(), outputs=("x_r", "u_ff"), required=("x_r",))
    out = comp.simulate({}, n=len(kept.t))
    comp.close()
    assert np.array_equal(out["x_r"], kept.x_r) and np.array_equal(out["u_ff"], kept.u_ff)
    # fmpy, with the DefaultExperiment the export wrote (the table's span and step)
    res = simulate_fmu(str(path), output=["x_r"], output_interval=kept.step)
    assert len(res) == len(kept.t) and np.array_equal(res["x_r"], kept.x_r)


@pytest.mark.parametrize("version", [2, 3])
def test_player_template_without_table_fails_clearly(fmus, capfd, version):
    """The built template reads the resource folder it is given, finds no table, says so."""
    with pytest.raises(Exception, match="ExitInitializationMode"):
        simulate_fmu(str(fmubuild.fmu_path(export.PLAYER, version)))
    out = capfd.readouterr()
    assert "cannot open the reference table" in out.out + out.err
    assert "resources/reference.csv" in out.out + out.err


def _libcosim_replay(player, plant, params, n, step):
    """Player and plant connected under libcosim; plant x at t_1 .. t_n-1 (NaN at t_0)."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimSlave import CosimLocalSlave
    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_step_size(step_size=int(round(step * 1e9)))
    ip = ex.add_local_slave(local_slave=CosimLocalSlave(fmu_path=str(player), instance_name="player"))
    iq = ex.add_local_slave(local_slave=CosimLocalSlave(fmu_path=str(plant), instance_name="plant"))
    vp = {v.name.decode(): v.reference for v in ex.slave_variables(ip)}
    vq = {v.name.decode(): v.reference for v in ex.slave_variables(iq)}
    for name, value in params.items():
        ex.integer_initial_value(iq, vq[name], int(value))
    for sig in ("x_r", "u_ff"):
        ex.connect_real_variables(ip, vp[sig], iq, vq[sig])
    return libcosim_observe(ex, iq, vq["x"], n)


def _check_replay(x, run_dir, kept, exact=True):
    """x: the plant's measured position replayed (sample 0, the sensor's reading at rest
    before any input acts, taken from the run: libcosim cannot observe it)."""
    sig = kept_iteration(run_dir, kept)
    x = x.copy()
    x[0] = sig["x"][0]
    e_rms = tracking_metrics(x, sig["x_d"])["e_rms"]
    assert abs(e_rms - kept.e_rms) <= 0.01 * kept.e_rms, (e_rms, kept.e_rms)
    if exact:   # the same sequence the run fed the plant: equal to the CSV's 12 digits
        assert np.max(np.abs(x - sig["x"])) < 1e-9
    return e_rms


def test_player_replays_the_kept_e_rms_under_libcosim(run_dir, kept, fmus, in_tmp):
    player = export.export_reference(run_dir, "fmu", in_tmp / "player.fmu")
    x = _libcosim_replay(player, fmus[2], kept.parameters, len(kept.t), kept.step)
    _check_replay(x, run_dir, kept)


def test_ssp_archive_is_well_formed(run_dir, kept, in_tmp):
    from fmpy.ssp.ssd import read_ssd
    ssp = system_export.export_system(run_dir, "ssp", in_tmp / "replay.ssp")
    with zipfile.ZipFile(ssp) as z:
        assert set(z.namelist()) == {"SystemStructure.ssd", "resources/ReferencePlayer.fmu", "resources/PiezoStage.fmu"}
        ssd_text = z.read("SystemStructure.ssd").decode()
    ssd = read_ssd(str(ssp))    # validates against the SSP 1.0 schema
    comps = {c.name: c for c in ssd.system.elements}
    assert set(comps) == {"player", "plant"}
    links = {(c.startElement, c.startConnector, c.endElement, c.endConnector) for c in ssd.system.connections}
    assert links == {("player", "x_r", "plant", "x_r"), ("player", "u_ff", "plant", "u_ff")}
    import xml.etree.ElementTree as ET
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
          "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon"}
    root = ET.fromstring(ssd_text)
    unit = {(c.get("name"), c.get("kind")): c.find("ssc:Real", ns).get("unit")
            for c in root.iterfind(".//ssd:Connector", ns)}
    assert unit[("x_r", "output")] == "um" and unit[("u_ff", "input")] == "V"
    assert {u.name for u in ssd.units} == {"um", "V"}
    assert [(p.name, p.value) for p in system_export.ssp_parameter_set(ssp).parameters] == [("plant.noise_seed", "3")]
    assert_omsimulator_reads(ssd_text, kept.step, provenance=True)


@pytest.mark.parametrize("method", [None, "Online-RBFNN, periodic disturbance"])
def test_ssp_runs_under_libcosim_like_our_master(run_dir, in_tmp, method):
    """Default method, and one whose plant has parameters of its own (dist_amp, dist_freq)."""
    from libcosimpy.CosimExecution import CosimExecution
    kept = export.load_reference(run_dir, method=method)
    ssp = system_export.export_system(run_dir, "ssp", in_tmp / "replay.ssp", method=method)
    ex = CosimExecution.from_ssp_file(str(ssp))      # step size from the SSD's OSP annotation
    iq = ex.slave_index_from_instance_name("plant")
    vq = {v.name.decode(): v.reference for v in ex.slave_variables(iq)}
    _check_replay(libcosim_observe(ex, iq, vq["x"], len(kept.t)), run_dir, kept)


def test_ssp_runs_under_fmpy_like_our_master(run_dir, kept, in_tmp):
    from fmpy.ssp.simulation import simulate_ssp
    ssp = system_export.export_system(run_dir, "ssp", in_tmp / "replay.ssp")
    n = len(kept.t)
    res = simulate_ssp(str(ssp), stop_time=float(kept.t[-1]), step_size=kept.step)   # no parameter_set needed
    # fmpy's row k holds the values after the step from t_k; its connectors start at 0, so
    # the plant sees x_r = 0 instead of x_r(t_0) during the first step only
    x = np.concatenate([[np.nan], res["plant.x"][: n - 1]])
    _check_replay(x, run_dir, kept, exact=False)
    assert np.array_equal(res["plant.x_r"][: n - 1], kept.x_r[1:])


def test_osp_system_runs_under_libcosim(run_dir, kept, in_tmp):
    from libcosimpy.CosimExecution import CosimExecution
    xml = system_export.export_system(run_dir, "osp", in_tmp / "osp")
    assert xml.name == "OspSystemStructure.xml" and (xml.parent / "PiezoStage.fmu").exists()
    ex = CosimExecution.from_osp_config_file(str(xml.parent))
    iq = ex.slave_index_from_instance_name("plant")
    vq = {v.name.decode(): v.reference for v in ex.slave_variables(iq)}
    _check_replay(libcosim_observe(ex, iq, vq["x"], len(kept.t)), run_dir, kept)


def test_bad_run_folders_name_the_file(run_dir, tmp_path):
    with pytest.raises(export.ExportError, match="metrics.json"):
        export.load_reference(tmp_path)
    bad = tmp_path / "bad"
    shutil.copytree(run_dir, bad)
    with pytest.raises(export.ExportError, match="no method 'nope'"):
        export.load_reference(bad, method="nope")
    with pytest.raises(export.ExportError, match="iterations 1..3, not 7"):
        export.load_reference(bad, iteration=7)
    (bad / "Online-RBFNN" / "iter_002.csv").unlink()
    with pytest.raises(export.ExportError, match="iter_002.csv"):
        export.load_reference(bad, iteration=2, method="Online-RBFNN")
    (bad / "Online-RBFNN" / "iter_003.csv").write_text("time,x_d\n0,0\n")
    with pytest.raises(export.ExportError, match="iter_003.csv: no column 'x_r'"):
        export.load_reference(bad, method="Online-RBFNN")
    (bad / "metrics.json").write_text("{not json")
    with pytest.raises(export.ExportError, match="metrics.json: cannot be read as JSON"):
        export.load_reference(bad)
    with pytest.raises(export.ExportError, match="reference format 'xls'"):
        export.export_reference(run_dir, "xls", tmp_path / "x.xls")


@pytest.mark.parametrize("version,folder", [(2, "win64"), (3, "x86_64-windows")])
def test_player_win64_binaries_export_the_fmi_functions(run_dir, in_tmp, version, folder):
    objdump = shutil.which("x86_64-w64-mingw32-objdump")
    if objdump is None:
        pytest.skip("x86_64-w64-mingw32-objdump not installed (apt-get install gcc-mingw-w64-x86-64)")
    path = export.export_reference(run_dir, "fmu", in_tmp / "player.fmu", fmi_version=version)
    dll = f"binaries/{folder}/{export.PLAYER}.dll"
    with zipfile.ZipFile(path) as z:
        if dll not in z.namelist():
            pytest.skip("the build skipped win64 (no cross compiler when it ran)")
        z.extract(dll, in_tmp)
    dump = subprocess.run([objdump, "-p", str(in_tmp / dll)], capture_output=True, text=True).stdout
    assert "pei-x86-64" in dump
    prefix = f"fmi{version}"
    for fn in ("Instantiate", "DoStep", "FreeInstance", "Reset", "GetReal" if version == 2 else "GetFloat64"):
        name = prefix + (fn if version == 2 or fn != "Instantiate" else "InstantiateCoSimulation")
        assert name in dump, name


def test_player_finds_its_resources_in_a_path_with_spaces(run_dir, kept, in_tmp):
    """FMI 2 passes the resources as a percent-encoded file:// URI; FMI 3 as a plain path."""
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave
    for version, cls in ((2, FMU2Slave), (3, FMU3Slave)):
        path = export.export_reference(run_dir, "fmu", in_tmp / f"p{version}.fmu", fmi_version=version)
        where = in_tmp / f"a folder with spaces & 100% odd {version}"
        with zipfile.ZipFile(path) as z:
            z.extractall(where)
        from fmpy import read_model_description
        md = read_model_description(str(path))
        s = cls(guid=md.guid, unzipDirectory=str(where), modelIdentifier=export.PLAYER, instanceName="p")
        s.instantiate()
        if version == 2:
            s.setupExperiment(startTime=0.0)
            s.enterInitializationMode()
        else:
            s.enterInitializationMode(startTime=0.0)
        s.exitInitializationMode()
        get = s.getReal if version == 2 else s.getFloat64
        assert get([1]) == [kept.x_r[0]]
        s.doStep(0.0, 5 * kept.step)
        assert get([1]) == [kept.x_r[5]]
        s.terminate()
        s.freeInstance()


def test_player_rejects_a_bad_table(run_dir, in_tmp, capfd):
    path = export.export_reference(run_dir, "fmu", in_tmp / "p.fmu")
    bad = fmubuild.repack(path, in_tmp / "bad.fmu", {export.TABLE: b"time,x_r,u_ff\n0,1,0\n0.0001,2,0\n0.0003,3,0\n"})
    with pytest.raises(Exception, match="ExitInitializationMode"):
        simulate_fmu(str(bad))
    out = capfd.readouterr()
    assert "row 2 is at t = 0.0001 s, expected 0.00015 s" in out.out + out.err


def test_exports_carry_what_reproduces_the_run(run_dir, kept, in_tmp):
    """From the exported files alone (sidecar json, .mat info): the plant, its sha256, its parameters
    and noise seed of that iteration, and the replay gives the run's e_rms."""
    import hashlib
    from scipy.io import loadmat
    csv = export.export_reference(run_dir, "csv", in_tmp / "ref.csv")
    meta = json.loads(csv.with_name("ref.csv.json").read_text())
    assert meta["sensor_noise_seed"] == 3 and meta["plant_parameters"] == {"noise_seed": 3}
    assert meta["plant_fmu_sha256"] == hashlib.sha256(open(meta["plant_fmu"], "rb").read()).hexdigest()
    info = loadmat(export.export_reference(run_dir, "mat", in_tmp / "ref.mat"), squeeze_me=True)["info"]
    assert int(info["sensor_noise_seed"]) == 3 and str(info["plant_fmu_sha256"]) == meta["plant_fmu_sha256"]
    assert int(info["plant_parameters"].item()["noise_seed"]) == 3
    table = np.genfromtxt(csv, delimiter=",", names=True)
    res = simulate_fmu(meta["plant_fmu"], input=table, start_values=meta["plant_parameters"], output=["x"],
                       stop_time=float(table["time"][-1]), output_interval=meta["sample_time_s"])
    _check_replay(res["x"], run_dir, kept)


def test_exports_leave_no_temporary_files_and_honour_the_umask(run_dir, in_tmp, capsys):
    import os
    from reflearn.cli import main
    old = os.umask(0o027)
    try:
        for fmt in ("csv", "mat", "fmu"):
            assert main(["export", str(run_dir), "--reference", fmt, "--out", str(in_tmp / f"ref.{fmt}"), "--json"]) == 0
            assert json.loads(capsys.readouterr().out)["path"] == str(in_tmp / f"ref.{fmt}")
        system_export.export_system(run_dir, "ssp", in_tmp / "replay.ssp")
    finally:
        os.umask(old)
    files = sorted(p.name for p in in_tmp.iterdir())
    assert files == ["ref.csv", "ref.csv.json", "ref.fmu", "ref.mat", "replay.ssp"]
    assert {oct(p.stat().st_mode & 0o777) for p in in_tmp.iterdir()} == {oct(0o640)}


@pytest.fixture(scope="module")
def vendor_run(fmus, tmp_path_factory):
    """scenarios/vendor_swap.toml over 0.3 s: the plant in metres (setpoint / position), a factor 1e-6."""
    root = tmp_path_factory.mktemp("vendor")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(root)
        resolved = scenario.load(str(REPO / "scenarios/vendor_swap.toml"), ['run.out="v"', "trajectory.duration=0.3"])
        return run_scenario(resolved, quiet=True).resolve()


def test_vendor_systems_run_under_libcosim_and_fmpy_like_our_master(vendor_run, in_tmp):
    """A plant in metres: the exported system carries the reference in the plant's units and the run's
    parameters as the plant copy's start values, so fmpy (which applies neither the SSD's
    LinearTransformation nor its parameter bindings) runs it as libcosim does, without parameter_set."""
    from fmpy.ssp.simulation import simulate_ssp
    from libcosimpy.CosimExecution import CosimExecution
    kept = export.load_reference(vendor_run)
    ssp = system_export.export_system(vendor_run, "ssp", in_tmp / "vendor.ssp")
    with zipfile.ZipFile(ssp) as z:
        assert "LinearTransformation" not in z.read("SystemStructure.ssd").decode()
    osp = system_export.export_system(vendor_run, "osp", in_tmp / "vendor_osp")
    sig, n = kept_iteration(vendor_run, kept), len(kept.t)
    for ex in (CosimExecution.from_ssp_file(str(ssp)), CosimExecution.from_osp_config_file(str(osp.parent))):
        iq = ex.slave_index_from_instance_name("plant")
        vq = {v.name.decode(): v.reference for v in ex.slave_variables(iq)}
        assert np.max(np.abs(libcosim_observe(ex, iq, vq["position"], n)[1:] * 1e6 - sig["x"][1:])) < 1e-9
    res = simulate_ssp(str(ssp), stop_time=float(kept.t[-1]), step_size=kept.step)
    x = np.concatenate([[np.nan], res["plant.position"][: n - 1] * 1e6])
    kept_um = export.load_reference(vendor_run)
    _check_replay(x, vendor_run, kept_um, exact=False)
    assert np.allclose(res["plant.setpoint"][: n - 1], kept.x_r[1:] * 1e-6, rtol=1e-15, atol=0)


def test_ssp_plant_copy_starts_with_the_runs_parameters(run_dir, kept, in_tmp):
    from fmpy import read_model_description
    ssp = system_export.export_system(run_dir, "ssp", in_tmp / "replay.ssp")
    with zipfile.ZipFile(ssp) as z:
        (in_tmp / "plant.fmu").write_bytes(z.read("resources/PiezoStage.fmu"))
    starts = {v.name: v.start for v in read_model_description(str(in_tmp / "plant.fmu")).modelVariables}
    assert kept.parameters == {"noise_seed": 3} and starts["noise_seed"] == "3"
    with zipfile.ZipFile(ssp) as z:
        ssd = z.read("SystemStructure.ssd").decode()
    sha = export.provenance(kept)["plant_fmu_sha256"]
    assert f'sensor_noise_seed="3" plant_fmu_sha256="{sha}"' in ssd
    assert validate_fmu(str(in_tmp / "plant.fmu")) == []
