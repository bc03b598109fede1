"""The model-based learners' Q and model chosen for the user (issue 26): Q from the identified loop's robust
margin and the first trial's error band, the error split at Q, and the plant identified once when a method
names no model. Real bundled FMUs through the master."""
import json

import numpy as np
import pytest

from reflearn import scenario
from reflearn.ident.model import load_model
from reflearn.learn import convergence
from reflearn.learn.ilc_filtered import FilteredIlcLearner
from reflearn.learn.ilc_norm_optimal import NormOptimalIlcLearner
from reflearn.master import run_scenario
from reflearn.results import RunFolder
from reflearn.tools.identify import identify


@pytest.fixture(scope="module")
def model(fmus, tmp_path_factory):
    """The nominal stage's x_r -> x model with its measured FRF (a 2 s identification run)."""
    out = tmp_path_factory.mktemp("ident")
    identify(scenario.parse({"run": {"name": "id"}}), out, plot=False)
    return out / "x_r"


def _run(tmp, trajectory, methods, iterations):
    raw = {"run": {"name": "q", "iterations": iterations, "out": str(tmp / "run")}, "trajectory": trajectory,
           "method": methods}
    root = run_scenario(scenario.parse(raw), quiet=True)
    return RunFolder(root).read_metrics(), root


def test_the_model_keeps_its_measured_frf_and_its_error_grows_where_it_was_not_excited(model):
    g = load_model(model)
    assert g.measured is not None and g.measured["averages"] >= 10
    f, resp, dg = convergence.model_error(g)
    rel = dg / np.abs(resp)
    inside, outside = rel[(f > 50) & (f < 1000)], rel[f > 4500]      # the excitation ends at 2 kHz
    # inside: the 3 % frequency shift's share mostly (8.6 % measured); outside: the H1 estimate's spread (thousands)
    assert np.median(inside) < 0.15 and np.median(outside) > 100 * np.median(inside)


def test_auto_q_sits_where_the_laws_margin_ends(model):
    """The inverse laws keep a margin far above the old fixed 1 kHz; the gain-and-lead law, whose phase error
    grows with frequency, gets a lower Q on the same loop."""
    g = load_model(model)
    inverse = NormOptimalIlcLearner(g.sample_time, g).q_cutoff
    filtered = FilteredIlcLearner(g.sample_time, g).q_cutoff
    lead = FilteredIlcLearner(g.sample_time, g, l="lead", gain=0.8).q_cutoff
    assert 2000 < inverse < 4500 and 2000 < filtered < 4500 and lead < 0.8 * inverse
    learner = NormOptimalIlcLearner(g.sample_time, g)
    c = learner.convergence()
    assert c["q_chosen"] == "auto" and c["predicted"] == "converges" and c["q_cutoff_hz"] == learner.q_cutoff


def test_auto_q_refuses_a_law_that_no_q_can_make_converge(model):
    g = load_model(model)
    with pytest.raises(ValueError, match="q_cutoff = 'auto'.*lower the learning gain"):
        FilteredIlcLearner(g.sample_time, g, gain=2.5).q_cutoff     # noqa: B018 - chosen when asked
    assert FilteredIlcLearner(g.sample_time, g, gain=2.5, q_cutoff=1000.0).q_cutoff == 1000.0
    with pytest.raises(ValueError, match="q_cutoff must be"):
        NormOptimalIlcLearner(g.sample_time, g, q_cutoff="high")


def test_auto_q_learns_a_300hz_sine_that_a_fixed_1khz_q_cannot_and_the_split_says_why(model, tmp_path):
    sine = {"kind": "sine", "wave": {"frequency": 300.0, "amplitude": 5.0, "periods": 30}}
    metrics, root = _run(tmp_path, sine, [
        {"name": "auto", "learner": "ilc_norm_optimal", "learner_options": {"model": str(model)}},
        {"name": "fixed", "learner": "ilc_norm_optimal", "learner_options": {"model": str(model), "q_cutoff": 1000.0}}],
        6)
    auto, fixed = metrics.methods["auto"], metrics.methods["fixed"]
    e_auto, e_fixed = ([it.e_rms for it in m.iterations] for m in (auto, fixed))
    assert e_auto[-1] < 0.5 * e_fixed[-1], (e_auto, e_fixed)
    last = fixed.iterations[-1]
    # what the fixed Q leaves above it, never learnt, is more than all that the auto Q leaves; the parts add up
    assert last.quoted["e_rms_above_band"] > 1.5 * e_auto[-1]
    assert last.quoted["e_rms_in_band"] ** 2 + last.quoted["e_rms_above_band"] ** 2 == pytest.approx(
        last.e_rms ** 2, rel=0.25)             # the zero-phase low-pass is not an exact projection
    assert auto.convergence["q_cutoff_hz"] > 2000 and fixed.convergence["q_cutoff_hz"] == 1000.0
    report = (root / "report.md").read_text()
    assert "chosen from the identified loop" in report and "| auto e_rms_above_band |" in report


def test_auto_q_follows_a_slow_tasks_error_band(model, tmp_path):
    """On a slow NURBS the first trial's error ends near 100 Hz: Q comes down to about twice that, so the
    learner does not learn the sensor noise above it."""
    metrics, _ = _run(tmp_path, {"kind": "nurbs", "seed": 1000, "duration": 1.0},
                      [{"name": "auto", "learner": "ilc_norm_optimal", "learner_options": {"model": str(model)}}], 3)
    c = metrics.methods["auto"].convergence
    assert 40 < c["q_cutoff_hz"] < 600 and c["q_chosen"] == "auto" and c["predicted"] == "converges"


def test_a_method_without_a_model_identifies_its_plant_once(fmus, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    methods = [{"name": "Combined", "generator": "linear_inverse", "learner": "ilc_norm_optimal"}]
    traj = {"kind": "sine", "wave": {"frequency": 100.0, "amplitude": 5.0, "periods": 5}}
    metrics, _ = _run(tmp_path, traj, methods, 2)
    folders = list((tmp_path / "models").glob("ident-*"))
    assert len(folders) == 1 and (folders[0] / "x_r.json").exists()
    stamp = (folders[0] / "x_r.npz").stat().st_mtime_ns
    e = [it.e_rms for it in metrics.methods["Combined"].iterations]
    assert e[1] < e[0]
    _run(tmp_path / "again", traj, methods, 1)
    assert (folders[0] / "x_r.npz").stat().st_mtime_ns == stamp          # identified once, then reused
    raw = {"run": {"name": "q", "iterations": 1, "out": str(tmp_path / "stiff")}, "trajectory": traj,
           "plant": {"parameters": {"Ki": 3000.0}}, "method": methods}
    run_scenario(scenario.parse(raw), quiet=True)
    assert len(list((tmp_path / "models").glob("ident-*"))) == 2       # another plant, its own model
    json.loads((folders[0] / "identify.json").read_text())
