"""The learners on the real plant FMU: RBFNN online learning, ILC, safety, the DNN generator."""
import dataclasses
import json
import warnings

import numpy as np
import pytest

from reflearn import scenario
from reflearn.roles import Command, IterationRecord
from reflearn.dnn.data import collect
from reflearn.dnn.features import features
from reflearn.dnn.generator import DnnGenerator
from reflearn.dnn.network import ModelError, Network
from reflearn.dnn.store import ensure_model
from reflearn.dnn.train import train
from reflearn.master import run_scenario
from reflearn.wiring import make_plant
from reflearn.learn.rbfnn import RbfnnLearner

from conftest import SMALL_DNN as BASE


def run(in_tmp, methods: str, iters=6, extra=()):
    path = in_tmp / "s.toml"
    path.write_text(BASE.format(iters=iters) + methods)
    root = run_scenario(scenario.load(path, list(extra)), file=path, quiet=True)
    return json.loads((root / "metrics.json").read_text()), root


def test_rbfnn_initial_fit_reproduces_the_initial_reference():
    t = np.arange(2000) * 1e-4
    x_d = 30 + 20 * np.sin(2 * np.pi * 3 * t)
    learner = RbfnnLearner(sample_time=1e-4)
    cmd = learner.start(t, x_d, Command(x_d + 0.1))
    assert np.max(np.abs(cmd.x_r - (x_d + 0.1))) < 1e-6
    assert learner.init_epochs > 1                       # it is a descent, not a copy
    assert 0.79 < learner.learning_gain < 0.81


def test_rbfnn_update_is_eq22_pointwise():
    t = np.arange(1000) * 1e-4
    x_d = 10 + 5 * np.sin(2 * np.pi * 5 * t)
    learner = RbfnnLearner(sample_time=1e-4, cutoff=0)
    cmd = learner.start(t, x_d, Command(x_d.copy()))
    e = 0.01 * np.sin(2 * np.pi * 5 * t)
    rec = IterationRecord(1, t, x_d, cmd.x_r, None, x_d + e, {"e_rms": 0.01})
    new = learner.update(rec)
    eps = np.gradient(e, 1e-4) + learner.alpha * e
    expected = cmd.x_r - learner.alpha * learner.K * learner.Q * np.sum(learner.S ** 2, axis=1) * eps
    assert np.allclose(new.x_r, expected, atol=1e-12)


def test_rbfnn_network_parameters_only_set_the_gain():
    """With Z_k fixed, Eq. (22) is x_r -= L (e + e'/alpha), L = alpha^2 K Q |S|^2 (then the robustness filter):
    K, nodes, spacing and width change nothing but L. Given without Q they would change nothing at all and
    are refused; with Q they set L the paper's way, and two learners of the same L and alpha update alike."""
    for options in ({"nodes": 9}, {"K": 0.1, "width": 0.02}, {"spacing": 0.5}):
        with pytest.raises(ValueError, match="change nothing"):
            RbfnnLearner(sample_time=1e-4, **options)
    with pytest.raises(ValueError, match="give one"):
        RbfnnLearner(sample_time=1e-4, gain=0.5, Q=1e-5)
    paper = RbfnnLearner(sample_time=1e-4, alpha=110.0, K=0.04, Q=1e-4)       # Section 5.3's values
    assert paper.learning_gain == pytest.approx(110.0 ** 2 * 0.04 * 1e-4 * float(np.sum(paper.activations(
        np.zeros((1, 2))) ** 2)), rel=1e-12) and 0.08 < paper.learning_gain < 0.09
    wide = RbfnnLearner(sample_time=1e-4, nodes=9, spacing=0.5, width=0.02, K=0.3, Q=2.6e-6)   # the network
    assert 0.6 < wide.learning_gain < 0.61
    same = RbfnnLearner(sample_time=1e-4, gain=wide.learning_gain)
    t = np.arange(1000) * 1e-4
    x_d = 10 + 5 * np.sin(2 * np.pi * 5 * t)
    a, b = wide.start(t, x_d, Command(x_d.copy())), same.start(t, x_d, Command(x_d.copy()))
    x = x_d + 0.01 * np.sin(2 * np.pi * 40 * t)
    for j in (1, 2):
        a = wide.update(IterationRecord(j, t, x_d, a.x_r, None, x, {"e_rms": 0.01 / j}))
        b = same.update(IterationRecord(j, t, x_d, b.x_r, None, x, {"e_rms": 0.01 / j}))
        assert np.max(np.abs(a.x_r - b.x_r)) < 1e-12


def test_rbfnn_robustness_filter_low_passes_the_correction():
    """q_cutoff: x_r = x_init + Q(c), c the correction after Eq. (22); 0 gives Eq. (22) alone."""
    from reflearn.signals import zero_phase_lowpass
    t = np.arange(2000) * 1e-4
    x_d = 10 + 5 * np.sin(2 * np.pi * 5 * t)
    first = Command(x_d + 0.2)
    plain, filtered = RbfnnLearner(sample_time=1e-4, q_cutoff=0.0), RbfnnLearner(sample_time=1e-4, q_cutoff=800.0)
    c0, c1 = plain.start(t, x_d, first), filtered.start(t, x_d, first)
    x = x_d + 0.01 * np.sin(2 * np.pi * 30 * t) + 0.002 * np.sin(2 * np.pi * 2500 * t)
    rec = lambda cmd: IterationRecord(1, t, x_d, cmd.x_r, None, x, {"e_rms": 0.01})      # noqa: E731
    n0, n1 = plain.update(rec(c0)), filtered.update(rec(c1))
    expected = first.x_r + zero_phase_lowpass(n0.x_r - first.x_r, 800.0, 1e-4)
    assert np.max(np.abs(n1.x_r - expected)) < 1e-9
    assert np.max(np.abs(filtered.reference() - n1.x_r)) < 1e-12        # the weights represent it


def test_online_learning_converges_to_the_noise_floor(fmus, in_tmp):
    m, _ = run(in_tmp, "[[method]]\nname='on'\nlearner='rbfnn'\n", iters=6)
    its = m["methods"]["on"]["iterations"]
    assert its[-1]["e_rms"] < 1.5 * m["noise_floor_rms"]
    assert its[-1]["e_rms"] < its[0]["e_rms"] / 50


def test_online_learning_cancels_a_repetitive_disturbance(fmus, in_tmp):
    m, _ = run(in_tmp, "[[method]]\nname='on'\nlearner='rbfnn'\nparameters={dist_amp=2.0, dist_freq=50.0}\n", iters=6)
    its = m["methods"]["on"]["iterations"]
    assert its[-1]["e_rms"] < 2 * m["noise_floor_rms"] and its[0]["e_rms"] > 0.3


def test_too_large_gain_stops_safely_and_keeps_the_best(fmus, in_tmp):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m, root = run(in_tmp, "[[method]]\nname='hot'\nlearner='rbfnn'\nlearner_options={gain=3.5}\n", iters=12)
    assert any("outside (0, 2)" in str(w.message) for w in caught)
    entry = m["methods"]["hot"]
    assert entry["status"] == "stopped" and "grew for 3 iterations" in entry["message"], entry["message"]
    best = min(range(len(entry["iterations"])), key=lambda i: entry["iterations"][i]["e_rms"]) + 1
    assert entry["final_iteration"] == best
    kept = np.genfromtxt(root / "hot" / "final_reference.csv", delimiter=",", names=True)["x_r"]
    ran = np.genfromtxt(root / "hot" / f"iter_{best:03d}.csv", delimiter=",", names=True)["x_r"]
    assert np.allclose(kept, ran, atol=1e-9)


def test_ilc_reference_converges_and_ilc_uff_needs_the_input(fmus, in_tmp):
    m, _ = run(in_tmp, "[[method]]\nname='ilc'\nlearner='ilc_reference'\n", iters=4)
    its = m["methods"]["ilc"]["iterations"]
    assert its[-1]["e_rms"] < its[0]["e_rms"] / 20
    m, _ = run(in_tmp, "[[method]]\nname='u'\nlearner='ilc_uff'\n", iters=2)
    assert len(m["methods"]["u"]["iterations"]) == 2


def test_onnx_graph_and_torch_compute_the_stored_network(small_model):
    """model.onnx is derived from network.npz: onnxruntime and a torch MLP built from the same
    weights agree, so the graph is the network and not something read back by pattern."""
    import torch
    _, plant, model_dir, _ = small_model
    from reflearn.trajectories import NurbsSpec, random_nurbs
    t, x_d = random_nurbs(NurbsSpec(seed=77, duration=0.5))
    feats = features(x_d, plant.step)
    net = Network.load(model_dir)
    layers = []
    for i, (W, b) in enumerate(net.layers):
        lin = torch.nn.Linear(W.shape[1], W.shape[0], dtype=torch.float64)
        lin.weight.data, lin.bias.data = torch.tensor(W), torch.tensor(b)
        layers += [lin] + ([torch.nn.Tanh()] if i < len(net.layers) - 1 else [])
    with torch.no_grad():
        z = torch.tensor((feats - net.mean) / net.std)
        expected = feats[:, 0] + torch.nn.Sequential(*layers)(z).numpy()[:, 0] * net.y_scale
    assert np.max(np.abs(DnnGenerator(model_dir).predict(feats) - expected)) < 1e-9
    assert np.ptp(expected) > 1          # a real reference, not a constant


def test_training_is_reproducible(small_model):
    resolved, plant, _, _ = small_model
    data = collect(plant, [1], 0.5, log=lambda *_: None)
    a = train(data, plant.step, hidden=(16,), epochs=3, seed=4, log=lambda *_: None)
    b = train(data, plant.step, hidden=(16,), epochs=3, seed=4, log=lambda *_: None)
    assert a[2]["val"] == b[2]["val"]
    assert all(np.array_equal(wa, wb) for (wa, _), (wb, _) in zip(a[1].layers, b[1].layers))


def test_a_changed_plant_refuses_the_stale_model(small_model):
    resolved, _, model_dir, _ = small_model
    changed = make_plant(dataclasses.replace(resolved.plant, parameters={"k": 1.1}))
    with pytest.raises(ModelError, match="plant_parameters"):
        ensure_model(resolved, resolved.methods[0], changed)


def test_dnn_generator_cuts_the_error(small_model, in_tmp):
    _, _, model_dir, _ = small_model
    m, _ = run(in_tmp, f"[[method]]\nname='PID'\n[[method]]\nname='dnn'\ngenerator='dnn'\nmodel='{model_dir}'\n", iters=1)
    pid, dnn = (m["methods"][k]["iterations"][0]["e_rms"] for k in ("PID", "dnn"))
    assert dnn < 0.5 * pid


def test_model_folder_that_is_not_a_model_is_refused(tmp_path):
    (tmp_path / "model.json").write_text('{"format": "something-else"}')
    (tmp_path / "model.onnx").write_bytes(b"not onnx")
    with pytest.raises(ModelError, match="format"):
        DnnGenerator(tmp_path)
