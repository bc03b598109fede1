"""The DNN trained for the tasks stage users run ([dnn] family = "tasks", issue 27): its training waves, the
linear part folded into the network, the family resolved from the stage, and its first trials on tasks held
out from every choice made for it (the real bundled PiezoStage, onnxruntime, the C generator FMU).

Measured on the nominal PiezoStage (first-trial e_rms in nm; `reflearn tasks scenarios/tables/tasks.toml`
has the table's rows): 150 Hz sine over 0-60 um: linear inverse 2011, tasks DNN 1360 (600-670 without its
history); 30 Hz sawtooth over 0-40 um: 562 and 258 (330-345 without); the 100 Hz triangle over 0-20 um, a
nominal row, where the DNN without its history lost (826 against 231): 112."""
import json
import re

import numpy as np
import pytest

from reflearn import scenario
from reflearn.dnn.family import Family, family_trajectory
from reflearn.dnn.generator import DnnGenerator
from reflearn.dnn.network import N_FEATURES, Network, fold_linear
from reflearn.dnn.store import default_model_dir, model_key
from reflearn.export import generator as generator_export
from reflearn.fmi.component import FmuComponent
from reflearn.master import run_scenario
from reflearn.roles import FmuGenerator
from reflearn.scenario import ScenarioError
from reflearn.wiring import make_plant, with_method_dnn

HELD_OUT = {"sine150": {"kind": "sine", "wave": {"frequency": 150.0, "amplitude": 30.0, "periods": 20}},
            "sawtooth30": {"kind": "sawtooth", "wave": {"frequency": 30.0, "amplitude": 20.0, "periods": 5}}}
NOMINAL = {"triangle100": {"kind": "triangle", "wave": {"frequency": 100.0, "amplitude": 10.0, "periods": 20}}}


def _mlp(net: Network, f: np.ndarray) -> np.ndarray:
    h = (f - net.mean) / net.std
    for i, (W, b) in enumerate(net.layers):
        h = h @ W.T + b
        if i < len(net.layers) - 1:
            h = np.tanh(h)
    return f[:, 0] + net.y_scale * h[:, 0]


def test_the_folded_linear_part_is_the_linear_part_in_onnxruntime(tmp_path):
    rng = np.random.default_rng(3)
    sizes = [N_FEATURES, 16, 16, 16, 1]
    layers = [(rng.normal(0, 0.3, (b, a)), rng.normal(0, 0.1, b)) for a, b in zip(sizes[:-1], sizes[1:])]
    mean, std = rng.normal(0, 5, N_FEATURES), rng.uniform(0.5, 20, N_FEATURES)
    w, c = rng.normal(0, 1, N_FEATURES), 0.3
    plain = Network(1e-4, mean, std, 2.5, layers)
    folded = Network(1e-4, mean, std, 2.5, fold_linear(layers, w, c)).check("folded")
    assert [len(b) for _, b in folded.layers] == [17, 17, 17, 1]
    f = rng.normal(mean, 3 * std, (2000, N_FEATURES))
    want = _mlp(plain, f) + 2.5 * (((f - mean) / std) @ w + c)
    import onnxruntime as ort
    folded.to_onnx(tmp_path / "m.onnx")
    got = ort.InferenceSession(str(tmp_path / "m.onnx")).run(None, {"features": f})[0][:, 0]
    linear = np.abs(2.5 * (((f - mean) / std) @ w + c))
    assert np.max(np.abs(got - want)) < 1e-6 * max(1.0, linear.max())
    assert np.max(np.abs(got - _mlp(plain, f))) > 1.0            # the linear part is there


def test_the_family_runs_span_the_stroke_and_the_band_and_rest_between_tasks():
    fam = Family(band=300.0, stroke=(-10.0, 110.0), speed=28000.0)
    t, x = family_trajectory(fam, 4, 4.0, 1e-4)
    assert len(t) == len(x) == 40000 and np.all(np.isfinite(x))
    assert x.min() >= -10.0 - 1e-9 and x.max() <= 110.0 + 1e-9 and x.max() - x.min() > 60
    assert np.max(np.abs(np.diff(x))) / 1e-4 < 1.05 * 28000 * 1.6     # a multisine's peaks add up, a little
    spectrum = np.abs(np.fft.rfft(x - x.mean())) ** 2
    f = np.fft.rfftfreq(len(x), 1e-4)
    assert spectrum[(f > 100) & (f < 300)].sum() > 1e-4 * spectrum.sum()   # content up to the band
    assert x[0] == 0.0 and np.array_equal(x, family_trajectory(fam, 4, 4.0, 1e-4)[1])
    assert not np.array_equal(x, family_trajectory(fam, 5, 4.0, 1e-4)[1])


def _scenario(tmp_path, name: str, trajectory: dict, dnn: dict | None = None):
    raw = {"run": {"name": name, "iterations": 1, "out": str(tmp_path / name)},
           "plant": {"fmu": "bundled:PiezoStage"}, "trajectory": trajectory, "dnn": {"family": "tasks", **(dnn or {})},
           "method": [{"name": "Linear-inverse", "generator": "linear_inverse"},
                      {"name": "DNN", "generator": "dnn"}]}
    return scenario.parse(raw)


@pytest.fixture(scope="module")
def held_out(fmus, tmp_path_factory):
    """The two held-out tasks and a nominal one run with one tasks-family DNN (trained once, by the first run)."""
    import os
    root = tmp_path_factory.mktemp("family")
    here = os.getcwd()
    os.chdir(root)
    try:
        runs = {name: run_scenario(_scenario(root, name, traj), quiet=True)
                for name, traj in {**HELD_OUT, **NOMINAL}.items()}
    finally:
        os.chdir(here)
    models = list((root / "models").glob("dnn-*"))
    return root, runs, models


def test_the_tasks_family_is_drawn_from_the_stage(held_out):
    root, runs, models = held_out
    assert len(models) == 1                                   # trained once, reused by the second task
    key = json.loads((models[0] / "model.json").read_text())["key"]
    fam = key["training_family"]
    bandwidth = json.loads(next((root / "models").glob("ident-*/x_r.json")).read_text())["bandwidth_hz"]
    assert fam["band_hz"] == pytest.approx(3 * bandwidth) and 250 < fam["band_hz"] < 350
    assert fam["stroke_um"] == [-10.0, 110.0] and fam["derivative_cutoff_hz"] == 2000.0     # the profile's stroke
    assert key["dnn"] == {"family": "tasks"}
    assert fam["history_samples"] == [5, 10, 20, 50, 100, 200, 500]          # 0.5-50 ms at the stage's 10 kHz
    assert DnnGenerator(models[0]).history == fam["history_samples"]


@pytest.mark.parametrize("task, ratio", [("sine150", 0.8), ("sawtooth30", 0.6), ("triangle100", 0.7)])
def test_the_tasks_dnn_starts_below_the_linear_inverse(held_out, task, ratio):
    _, runs, _ = held_out
    m = json.loads((runs[task] / "metrics.json").read_text())["methods"]
    dnn, inverse = (m[k]["iterations"][0]["e_rms"] for k in ("DNN", "Linear-inverse"))
    assert dnn < ratio * inverse, (dnn, inverse)


def test_the_c_generator_fmu_runs_the_tasks_dnn_as_onnxruntime_does(held_out, tmp_path):
    _, _, models = held_out
    fmu = generator_export.export_generator(models[0], tmp_path / "gen.fmu", 2)
    t = np.arange(3000) * 1e-4
    x_d = 10 + 8 * np.sin(2 * np.pi * 150 * t) * np.minimum(1, t / 0.05)
    python = DnnGenerator(models[0]).generate(t, x_d).x_r
    comp = FmuComponent(fmu, inputs=("x_d",), outputs=("x_r",), required=("x_d", "x_r"), step=1e-4)
    x_r = FmuGenerator(comp).generate(t, x_d).x_r
    assert np.max(np.abs(x_r - python)) < 1e-9 and np.max(np.abs(python - x_d)) > 1.0


def test_a_bad_stroke_or_family_is_refused_naming_its_key(fmus, tmp_path):
    with pytest.raises(ScenarioError, match=r"dnn\.stroke.*low < high"):
        run_scenario(_scenario(tmp_path, "s", HELD_OUT["sine150"], {"stroke": [50.0, 10.0], "band": 300.0}),
                     quiet=True)
    raw = {"run": {"name": "f", "iterations": 1, "out": str(tmp_path / "f")}, "plant": {"fmu": "bundled:PiezoStage"},
           "trajectory": HELD_OUT["sine150"],
           "method": [{"name": "DNN", "generator": "dnn", "generator_options": {"family": "sines"}}]}
    with pytest.raises(ScenarioError, match=r"method\[0\]\.generator_options\.family.*'tasks'.*got 'sines'"):
        run_scenario(scenario.parse(raw), quiet=True)


def test_a_methods_own_seed_trains_its_own_model_and_a_bad_one_is_refused(fmus, tmp_path):
    """generator_options.seed: the method's own [dnn] seed (the seed table of docs/dnn-seeds.md), keyed into its
    model's folder; anything but a whole number in [dnn] seed's range is refused when the scenario is read, naming
    the option."""
    def dnn(name, **opts):
        return {"name": name, "generator": "dnn", "generator_options": {"family": "tasks", **opts}}
    raw = {"run": {"name": "f", "iterations": 1, "out": str(tmp_path / "f")}, "plant": {"fmu": "bundled:PiezoStage"},
           "trajectory": HELD_OUT["sine150"], "method": [dnn("A"), dnn("B", seed=3)]}
    resolved = scenario.parse(raw)
    a, b = (with_method_dnn(resolved, m) for m in resolved.methods)
    assert (a.dnn.seed, b.dnn.seed, a.dnn.family, b.dnn.family) == (0, 3, "tasks", "tasks")
    plant = make_plant(resolved.plant)
    plant.step = 1e-4
    assert default_model_dir(model_key(a.dnn, plant)) != default_model_dir(model_key(b.dnn, plant))
    for bad in ("one", -1, 2.5, True):
        raw["method"] = [dnn("C", seed=bad)]
        with pytest.raises(ScenarioError, match=rf"method\[0\]\.generator_options\.seed.*got {re.escape(repr(bad))}"):
            run_scenario(scenario.parse(raw), quiet=True)
