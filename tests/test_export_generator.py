"""reflearn export MODEL --generator fmu: the trained DNN generator as a self-contained C FMU
(fmus/DnnGenerator), checked against the onnxruntime generator under fmpy and libcosim."""
import json
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from conftest import WIN64, fmi_names, win64_dll_dump, SMALL_DNN
from reflearn import scenario
from reflearn.export import generator as generator_export, reference as export
from reflearn.fmi import build as fmubuild
from reflearn.roles import FmuGenerator
from reflearn.dnn.features import DESIRED_DELAY
from reflearn.dnn.generator import DnnGenerator
from reflearn.dnn.network import Network
from reflearn.fmi.component import FmuComponent
from reflearn.master import run_scenario
from reflearn.trajectories import NurbsSpec, random_nurbs

TOL = 1e-9   # um


@pytest.fixture(scope="module")
def gen_model(small_model):
    """(plant, model folder) of the shared small DNN (tests/conftest.py)."""
    return small_model[1], small_model[2]


@pytest.fixture(scope="module")
def c_fmus(gen_model, tmp_path_factory):
    _, model_dir = gen_model
    out = tmp_path_factory.mktemp("gen")
    return {v: generator_export.export_generator(model_dir, out / f"gen{v}.fmu", v) for v in (2, 3)}


@pytest.fixture(scope="module")
def trajectory(gen_model):
    """The test trajectory and the onnxruntime generator's x_r for it."""
    _, model_dir = gen_model
    t, x_d = random_nurbs(NurbsSpec(seed=99, duration=0.3))
    return t, x_d, DnnGenerator(model_dir).generate(t, x_d).x_r


def component(fmu, plant):
    return FmuComponent(fmu, inputs=("x_d",), outputs=("x_r",), required=("x_d", "x_r"), step=plant.step)


@pytest.mark.parametrize("version", [2, 3])
def test_the_c_generator_passes_fmpy_validate(c_fmus, version):
    assert validate_fmu(str(c_fmus[version])) == []
    with zipfile.ZipFile(c_fmus[version]) as z:
        names = set(z.namelist())
        xml = z.read("modelDescription.xml").decode()
    assert {"resources/weights.bin", "sources/model.c", "documentation/index.md"} <= names
    assert 'name="delay_samples"' in xml and 'name="Ts"' in xml


def test_weights_bin_holds_the_onnx_initialisers(gen_model, c_fmus):
    import onnx
    from onnx import numpy_helper
    _, model_dir = gen_model
    with zipfile.ZipFile(c_fmus[2]) as z:
        net = generator_export.read_weights(z.read("resources/weights.bin"))
    inits = {t.name: numpy_helper.to_array(t) for t in onnx.load(str(model_dir / "model.onnx")).graph.initializer}
    assert inits["mean"].dtype == np.float64          # export_onnx writes the graph in double
    assert net.sample_time == json.loads((model_dir / "model.json").read_text())["sample_time"]
    assert np.array_equal(net.mean, inits["mean"][0]) and np.array_equal(net.std, inits["std"][0])
    assert net.y_scale == inits["y_scale"][0] and len(net.layers) == 4
    stored = Network.load(model_dir)            # both are derived from the model's one network
    for i, ((W, b), (Ws, bs)) in enumerate(zip(net.layers, stored.layers)):
        assert np.array_equal(W, inits[f"W{i}"]) and np.array_equal(b, inits[f"b{i}"])
        assert np.array_equal(W, Ws) and np.array_equal(b, bs)


@pytest.mark.parametrize("version", [2, 3])
def test_the_c_generator_agrees_with_onnxruntime_under_fmpy(gen_model, c_fmus, trajectory, version):
    plant, _ = gen_model
    t, x_d, python = trajectory
    gen = FmuGenerator(component(c_fmus[version], plant))
    assert gen.delay == DESIRED_DELAY + 1 == 10
    x_r = gen.generate(t, x_d).x_r
    assert np.max(np.abs(x_r - python)) < TOL
    assert np.max(np.abs(x_r - x_d)) > 1e-3            # the network does something


def test_the_delay_convention_of_the_generator_fmu(gen_model, c_fmus, trajectory):
    """The step from t_k leaves x_r_off(k - 9); before that the output is the first x_d."""
    plant, _ = gen_model
    _, x_d, python = trajectory
    raw = component(c_fmus[2], plant).simulate({"x_d": x_d})["x_r"]   # sample m: after the step from t_{m-1}
    assert np.all(raw[:10] == x_d[0])
    assert np.max(np.abs(raw[10:] - python[:len(x_d) - 10])) < TOL


def test_the_c_generator_agrees_with_onnxruntime_under_libcosim(gen_model, c_fmus, trajectory):
    from reflearn.fmi.libcosim import run_libcosim
    plant, _ = gen_model
    _, x_d, python = trajectory
    delay = 10
    padded = np.concatenate([x_d, np.repeat(x_d[-1:], delay)])
    cosim = run_libcosim(c_fmus[2], {"x_d": padded}, ["x_r"], plant.step)["x_r"][delay:delay + len(x_d)]
    assert np.max(np.abs(cosim - python)) < TOL


def test_the_master_runs_it_like_the_onnxruntime_generator(gen_model, c_fmus, in_tmp):
    _, model_dir = gen_model
    path = in_tmp / "s.toml"
    path.write_text(SMALL_DNN.format(iters=1) + f"[[method]]\nname='dnn'\ngenerator='dnn'\nmodel='{model_dir}'\n"
                           f"[[method]]\nname='c'\ngenerator='fmu'\ngenerator_fmu='{c_fmus[2]}'\n")
    root = run_scenario(scenario.load(path), file=path, quiet=True)
    m = json.loads((root / "metrics.json").read_text())
    a, b = (m["methods"][k]["iterations"][0] for k in ("dnn", "c"))
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], float):
            assert b[key] == pytest.approx(a[key], rel=1e-9, abs=1e-12), key
        else:
            assert a[key] == b[key], key


def _simulate_in_a_subprocess(fmu, start_values="{}"):
    code = ("from fmpy import simulate_fmu\n"
            f"simulate_fmu(r'{fmu}', stop_time=0.01, start_values={start_values}, debug_logging=True)\n")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)


def test_the_template_and_a_wrong_sample_time_fail_at_initialisation(fmus, c_fmus):
    fmubuild.build_all(log=lambda *_: None)
    proc = _simulate_in_a_subprocess(fmubuild.fmu_path("DnnGenerator", 2))
    assert proc.returncode != 0
    assert "this FMU is the template" in proc.stdout + proc.stderr and "weights.bin" in proc.stdout + proc.stderr
    proc = _simulate_in_a_subprocess(c_fmus[3], "{'Ts': 2e-4}")
    assert proc.returncode != 0 and "was trained at 0.0001 s" in proc.stdout + proc.stderr


def test_a_folder_that_is_not_a_model_is_refused(gen_model, tmp_path):
    _, model_dir = gen_model
    with pytest.raises(export.ExportError, match="model.json: not found"):
        generator_export.export_generator(tmp_path)
    with pytest.raises(export.ExportError, match="not a folder"):
        generator_export.export_generator(tmp_path / "missing")
    bad = tmp_path / "bad"
    bad.mkdir()
    shutil.copy(model_dir / "model.json", bad / "model.json")
    with open(bad / "network.npz", "wb") as f:
        np.savez(f, W0=np.array([{"pickled": 1}], dtype=object))
    with pytest.raises(export.ExportError, match="network.npz: not a plain-array network file"):
        generator_export.export_generator(bad)
    meta = json.loads((model_dir / "model.json").read_text())
    (bad / "model.json").write_text(json.dumps({**meta, "output": "u_ff"}))
    with pytest.raises(export.ExportError, match="Forward-DNN"):
        generator_export.export_generator(bad)
    with pytest.raises(export.ExportError, match="FMI version"):
        generator_export.export_generator(model_dir, tmp_path / "x.fmu", 4)


def test_default_output_is_in_the_model_folder(gen_model):
    _, model_dir = gen_model
    out = generator_export.export_generator(model_dir, fmi_version=3)
    assert out == model_dir / "generator_c_fmi3.fmu" and out.exists()


@pytest.mark.parametrize("version,folder", WIN64)
def test_win64_binaries_are_pe32plus_dlls_exporting_fmi(c_fmus, tmp_path, version, folder):
    dump = win64_dll_dump(c_fmus[version], folder, "DnnGenerator", tmp_path)
    for name in fmi_names(version, ("Instantiate", "DoStep", "FreeInstance", "Reset",
                                    "GetReal" if version == 2 else "GetFloat64")):
        assert name in dump, name