"""The expert baselines of issue 19 on the real bundled stage: identification, model-based ILC,
convergence predictions, the linear inverse."""
import json

import numpy as np
import pytest

from reflearn import scenario
from reflearn.ident.model import load_model
from reflearn.tools.identify import identify

LINEAR = {"bw_Ad": 0.0, "bw_beta": 0.0, "bw_gamma": 0.0}      # the stage without its hysteresis


def _identify(tmp, parameters=None, duration=1.0):
    raw = {"run": {"name": "id"}, "plant": {"parameters": parameters or {}}, "identify": {"duration": duration}}
    return identify(scenario.parse(raw), tmp, plot=False)


@pytest.fixture(scope="module")
def nominal(fmus, tmp_path_factory):
    """The x_r -> x and u_ff -> x models of the default bundled stage (1 s identification run)."""
    out = tmp_path_factory.mktemp("ident")
    summary = _identify(out)
    return out, summary


def test_identify_recovers_bandwidth_and_delay(fmus, tmp_path):
    """The linear loop's design bandwidth (about 140 Hz: the stage's README's 130-140 Hz) and its
    1-sample computation delay, within 10 %."""
    s = _identify(tmp_path, LINEAR)["x_r"]
    assert s["bandwidth_hz"] == pytest.approx(140.0, rel=0.10)
    assert s["delay_samples"] == 1
    assert s["dc_gain"] == pytest.approx(1.0, abs=0.01)
    model = load_model(tmp_path / "x_r")
    assert model.sample_time == pytest.approx(1e-4) and model.input_unit == "um"
    assert json.loads((tmp_path / "identify.json").read_text())["channels"]["x_r"]["delay_samples"] == 1


def test_identified_fir_matches_measured_response(nominal):
    """With its hysteresis the loop is slower (the Bouc-Wen element lowers the small-signal gain):
    the FIR agrees with the nonparametric FRF where the coherence is high, and the delay stays 1."""
    out, s = nominal
    assert s["x_r"]["delay_samples"] == 1
    assert 80.0 < s["x_r"]["bandwidth_hz"] < 120.0
    data = np.load(out / "x_r.npz")
    f, g, coh = data["freqs"], data["response"], data["coherence"]
    band = (f > 20) & (f < 1000) & (coh > 0.95)
    fir = load_model(out / "x_r").response(f[band])
    assert band.sum() > 50
    rel = np.abs(fir - g[band]) / np.abs(g[band])
    assert np.median(rel) < 0.03 and np.max(rel) < 0.15
    assert abs(s["u_ff"]["dc_gain"]) < 0.5         # the PID's integrator rejects u_ff at DC
