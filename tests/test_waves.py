"""Periodic tasks of one axis (issue 26): reflearn.waves' kinds, their rest, approach and refusals, the
metrics as stage users quote them, runs on the bundled stage, and `identify` on a resonant loop."""
import json
import math

import numpy as np
import pytest

from reflearn import metrics, scenario, waves
from reflearn.axes import SINGLE
from reflearn.results import IterationMetrics
from reflearn.scenario import ScenarioError

DT = 1e-4


def _moving(w: waves.Wave, p: waves.Pattern) -> np.ndarray:
    """The samples of the wave at full rate (between its speed-up and slow-down ramps)."""
    x = w.x[w.moving]
    n_ramp = int(math.ceil(p.ramp / DT))
    return x[n_ramp:len(x) - n_ramp]


def _derivatives(x):
    return np.diff(x) / DT, np.diff(x, 2) / DT ** 2


@pytest.mark.parametrize("kind,params", [
    ("sine", {"frequency": 100.0, "amplitude": 10.0, "periods": 20}),
    ("triangle", {"frequency": 20.0, "amplitude": 5.0, "offset": 30.0, "periods": 4}),
    ("triangle", {"frequency": 50.0, "amplitude": 5.0, "harmonics": 4, "periods": 5}),
    ("sawtooth", {"frequency": 20.0, "amplitude": 8.0, "periods": 4}),
    ("multisine", {"band": [10.0, 200.0], "count": 20, "amplitude": 6.0, "periods": 2}),
    ("multisine", {"frequencies": [20.0, 50.0], "amplitudes": [2.0, 1.0], "phases": [0.0, 1.0], "periods": 3}),
    ("chirp", {"frequency_start": 10.0, "frequency_end": 200.0, "amplitude": 4.0, "duration": 0.5}),
    ("chirp", {"frequency_start": 10.0, "frequency_end": 200.0, "sweep": "log", "rest_position": 5.0}),
])
def test_every_kind_starts_and_ends_at_rest_and_spans_its_amplitude(kind, params):
    """At rest at rest_position at both ends (velocity and acceleration 0 there), no step anywhere (position,
    velocity and acceleration continuous: bounded jumps per sample), peak-to-peak 2 x amplitude about offset."""
    w = waves.wave(kind, params, DT)
    p = waves.check(kind, params)
    rest = params.get("rest_position", 0.0)
    assert w.x[0] == rest and w.x[-1] == rest and len(w.t) == len(w.x) and w.t[1] == pytest.approx(DT)
    v, a = _derivatives(w.x)
    assert abs(v[0]) < 1e-6 and abs(v[-1]) < 1e-6 and abs(a[0]) < 1e-3 and abs(a[-1]) < 1e-3
    jerk = np.abs(np.diff(a))        # acceleration continuous: no jump per sample beyond a smooth wave's
    assert jerk.max() < 3 * 2 * np.pi * p.top_frequency[0] * DT * np.abs(a).max(), (jerk.max(), np.abs(a).max())
    x = w.x[w.moving]
    if "amplitudes" in params:
        half = (x.max() - x.min()) / 2
        assert 2.0 < half <= 3.0                               # at most the sum of the tones' amplitudes
    else:
        half = params.get("amplitude", 10.0)
        assert (x.max() - x.min()) / 2 == pytest.approx(half, rel=2e-3)
    centre = params.get("offset", rest + half)
    assert (x.max() + x.min()) / 2 == pytest.approx(centre, abs=2e-3 * half)


def test_a_sine_has_its_period_amplitude_and_offset():
    params = {"frequency": 100.0, "amplitude": 10.0, "offset": 40.0, "periods": 20, "rest_position": 0.0}
    w, p = waves.wave("sine", params, DT), waves.check("sine", params)
    x = _moving(w, p)
    assert np.allclose(x[100:], x[:-100], atol=1e-9)            # period 1 / 100 Hz = 100 samples
    assert x.max() == pytest.approx(50.0, abs=1e-6) and x.min() == pytest.approx(30.0, abs=1e-6)
    assert p.length == pytest.approx(0.2) and p.ramp == pytest.approx(0.01)
    spectrum = np.abs(np.fft.rfft(x - x.mean()))
    assert np.fft.rfftfreq(len(x), DT)[np.argmax(spectrum)] == pytest.approx(100.0, abs=1.0)


def test_a_triangle_runs_its_lines_at_constant_speed_with_rounded_turn_arounds():
    """Lines at v = 2 A / (T / 2 - tau + 2 tau / pi); each turn-around bounds the acceleration by v pi / tau;
    the scan window holds the middle 80 % of each line at full rate, where x_d is a straight line."""
    f, A, tau = 20.0, 10.0, 0.004
    params = {"frequency": f, "amplitude": A, "turnaround": tau, "periods": 6}
    w, p = waves.wave("triangle", params, DT), waves.check("triangle", params)
    T = 1 / f
    speed = 2 * A / (T / 2 - tau + 2 * tau / np.pi)
    v, a = _derivatives(_moving(w, p))
    assert np.abs(v).max() == pytest.approx(speed, rel=1e-3)
    assert np.abs(a).max() <= speed * np.pi / tau * 1.001
    inside = w.window
    assert inside is not None and inside.dtype == bool and len(inside) == len(w.x)
    v_all = np.gradient(w.x, DT)
    assert np.allclose(np.abs(v_all[inside]), speed, rtol=1e-6)          # straight, at full speed
    lines = 2 * (6 - 1)                   # the ramps (one period) slow half a period of the wave at each end
    per_line = 0.8 * (T / 2 - tau) / DT
    assert inside.sum() == pytest.approx(lines * per_line, rel=0.05)


def test_a_harmonic_triangle_holds_its_odd_harmonics_only():
    params = {"frequency": 50.0, "amplitude": 10.0, "harmonics": 3, "periods": 40}
    w, p = waves.wave("triangle", params, DT), waves.check("triangle", params)
    x = _moving(w, p)
    x = x[:len(x) // 200 * 200]                                 # whole periods (200 samples)
    spec = np.abs(np.fft.rfft(x - x.mean())) / len(x)
    freqs = np.fft.rfftfreq(len(x), DT)
    lines = {round(f) for f in freqs[spec > 1e-3 * spec.max()]}
    assert lines == {50, 150, 250}
    at = lambda f: spec[np.argmin(np.abs(freqs - f))]
    assert at(150) / at(50) == pytest.approx(1 / 9, rel=1e-6) and at(250) / at(50) == pytest.approx(1 / 25, rel=1e-6)


def test_a_sawtooth_scan_line_ramps_up_linearly_and_returns_quickly():
    f, A, retrace = 20.0, 10.0, 0.2
    params = {"frequency": f, "amplitude": A, "retrace": retrace, "periods": 5, "window": 0.5}
    w, p = waves.wave("sawtooth", params, DT), waves.check("sawtooth", params)
    v = np.gradient(w.x, DT)
    up = v[w.window]
    assert np.ptp(up) < 1e-5 * up.max() and up.min() > 0                # the window: one constant speed
    v_full = np.diff(_moving(w, p)) / DT
    assert v_full.min() < -5 * up.max()                                  # the return: much faster, downwards
    T = 1 / f
    assert w.window.sum() == pytest.approx(4 * 0.5 * (1 - retrace) * T / DT, rel=0.02)   # 4 full-rate lines


def test_a_schroeder_multisine_has_its_tones_and_a_low_crest_factor():
    params = {"band": [10.0, 300.0], "count": 30, "amplitude": 5.0, "periods": 4}
    w, p = waves.wave("multisine", params, DT), waves.check("multisine", params)
    x = _moving(w, p)
    period = int(round(1 / 10.0 / DT))                          # fundamental 10 Hz
    x = x[:len(x) // period * period]
    spec = np.abs(np.fft.rfft(x - x.mean())) / len(x)
    freqs = np.fft.rfftfreq(len(x), DT)
    tones = freqs[spec > 0.1 * spec.max()]
    assert np.allclose(tones, np.arange(10.0, 301.0, 10.0))
    crest = np.abs(x - x.mean()).max() / np.std(x)
    flat = {"frequencies": list(np.arange(10.0, 301.0, 10.0)), "phases": [0.0] * 30, "periods": 4}
    y = _moving(waves.wave("multisine", flat, DT), waves.check("multisine", flat))
    assert crest < 2.0 < np.abs(y - y.mean()).max() / np.std(y)       # zero phases: about 7.7


def test_a_chirp_sweeps_from_its_start_to_its_end_frequency():
    params = {"frequency_start": 20.0, "frequency_end": 200.0, "duration": 1.0, "ramp": 0.01}
    w = waves.wave("chirp", params, DT)
    x = w.x[w.moving]
    lows = np.nonzero((x[1:-1] < x[:-2]) & (x[1:-1] <= x[2:]))[0]
    assert len(lows) == pytest.approx((20 + 200) / 2 * 1.0, abs=2)      # cycles: the mean frequency x duration
    gaps, mid = np.diff(lows) * DT, (lows[1:] + lows[:-1]) / 2 * DT      # each cycle's length and time
    local = 1 / gaps[np.argmin(np.abs(mid - 0.5))]                      # at half the sweep: (20 + 200) / 2
    assert local == pytest.approx(110, rel=0.05) and 1 / gaps[-3] == pytest.approx(200, rel=0.05)


def test_a_wave_away_from_the_rest_position_gets_a_minimum_jerk_approach():
    params = {"frequency": 100.0, "amplitude": 5.0, "offset": 45.0, "periods": 10, "approach_speed": 800.0}
    w = waves.wave("sine", params, DT)
    lead = w.x[:w.moving.start + 1]
    assert lead[0] == 0.0 and lead[-1] == pytest.approx(40.0)         # from rest at 0 to the sine's lowest point
    v, a = _derivatives(w.x)
    n = w.moving.start
    assert np.abs(v[:n]).max() <= 800.0 and np.abs(v[:n]).max() > 0.9 * 800.0
    assert np.all(np.diff(lead) >= 0)                                   # monotonic, no overshoot
    assert abs(v[n]) < 1.0 and abs(v[n - 1]) < 1.0                    # it arrives at rest where the sine starts
    assert w.x[w.moving.stop] < 40.0 and w.x[-1] == 0.0                # and moves back to rest at the end
    assert len(w.x) - w.moving.stop - int(round(0.05 / DT)) == pytest.approx(1.875 * 40 / 800 / DT, abs=1)


def test_without_the_approach_a_wave_that_starts_elsewhere_is_refused_naming_the_step():
    with pytest.raises(waves.WaveError) as err:
        waves.check("sine", {"offset": 30.0, "amplitude": 10.0, "approach": False})
    assert err.value.param == "approach" and "step +20 um (from 0 to 20 um)" in str(err.value)
    waves.check("sine", {"amplitude": 10.0, "approach": False})       # starts at rest: no step, no refusal
    with pytest.raises(waves.WaveError, match="ends at"):             # a fractional period ends elsewhere
        waves.check("sine", {"amplitude": 10.0, "approach": False, "periods": 2.5})


def _parse(wave: dict, kind="sine", **trajectory):
    return scenario.parse({"run": {"name": "w"}, "trajectory": {"kind": kind, "wave": wave, **trajectory}})


@pytest.mark.parametrize("kind,wave,key,words", [
    ("sine", {"frequency": -3.0}, "trajectory.wave.frequency", "outside (0, 100000]"),
    ("sine", {"frequency": "fast"}, "trajectory.wave.frequency", "expected a number"),
    ("sine", {"bogus": 1}, "trajectory.wave.bogus", "unknown parameter of a sine"),
    ("sine", {"turnaround": 0.01}, "trajectory.wave.turnaround", "unknown parameter of a sine"),
    ("sine", {"periods": 3, "duration": 0.1}, "trajectory.wave.periods", "not both"),
    ("sine", {"offset": 50.0, "approach": False}, "trajectory.wave.approach", "the stage would step +40 um"),
    ("sine", {"approach": "yes"}, "trajectory.wave.approach", "expected true or false"),
    ("sine", {"ramp": 1.0}, "trajectory.wave.ramp", "longer than the sine itself"),
    ("triangle", {"frequency": 20.0, "turnaround": 0.03}, "trajectory.wave.turnaround", "longer than half the period"),
    ("triangle", {"turnaround": 0.01, "harmonics": 3}, "trajectory.wave.harmonics", "not both"),
    ("triangle", {"harmonics": 2.5}, "trajectory.wave.harmonics", "expected an integer"),
    ("triangle", {"window": 1.5}, "trajectory.wave.window", "outside (0, 1]"),
    ("sawtooth", {"retrace": 0.95}, "trajectory.wave.retrace", "outside (0, 0.9]"),
    ("multisine", {"frequencies": [10.0, math.pi]}, "trajectory.wave.duration", "no common period"),
    ("multisine", {"frequencies": [10.0, 20.0], "amplitudes": [1.0]}, "trajectory.wave.amplitudes", "1 values for 2"),
    ("multisine", {"band": [100.0, 10.0], "count": 5}, "trajectory.wave.band", "0 < low < high"),
    ("multisine", {"frequencies": [10.0], "amplitudes": [1.0], "amplitude": 2.0}, "trajectory.wave.amplitude",
     "not both"),
    ("chirp", {"periods": 3}, "trajectory.wave.periods", "a chirp has no period"),
    ("chirp", {"sweep": "cubic"}, "trajectory.wave.sweep", "expected 'linear' or 'log'"),
])
def test_a_bad_wave_parameter_is_refused_naming_its_key(kind, wave, key, words):
    with pytest.raises(ScenarioError) as err:
        _parse(wave, kind)
    assert err.value.key == key and words in str(err.value), str(err.value)


def test_a_wave_table_on_another_kind_and_a_wave_beyond_nyquist_are_refused(fmus):
    with pytest.raises(ScenarioError, match="only for a periodic task") as err:
        _parse({"frequency": 10.0}, "nurbs")
    assert err.value.key == "trajectory.wave"
    from reflearn.wiring import make_trajectory
    resolved = _parse({"frequency": 6000.0, "periods": 100})
    with pytest.raises(ScenarioError, match="Nyquist frequency 5000 Hz") as err:
        make_trajectory(resolved.trajectory, DT)
    assert err.value.key == "trajectory.wave.frequency"


def test_a_wave_scenario_reads_back_and_a_nurbs_scenarios_table_is_what_it_was():
    """scenario.json holds trajectory.wave for a wave only (a NURBS scenario's table and digest are unchanged)."""
    resolved = _parse({"frequency": 50.0, "amplitude": 3.0})
    data = resolved.to_dict()
    assert data["trajectory"]["wave"] == {"frequency": 50.0, "amplitude": 3.0}
    assert scenario.Scenario.from_dict(json.loads(json.dumps(data))) == resolved
    nurbs = scenario.parse({"run": {"name": "n"}})
    assert "wave" not in nurbs.to_dict()["trajectory"] and "wave" not in nurbs.identity_dict()["trajectory"]


# ---- the metrics as stage users quote them ----

def test_a_constant_error_gives_that_error_and_its_share_of_the_peak_to_peak():
    t = np.arange(2000) * DT
    x_d = 20.0 + 10.0 * np.sin(2 * np.pi * 50 * t)           # peak-to-peak 20 um
    window = np.zeros(len(t), bool)
    window[500:1500] = True
    m = metrics.tracking_metrics(x_d + 0.3, x_d, window)
    assert m["e_rms"] == pytest.approx(0.3) and m["e_max"] == pytest.approx(0.3)
    span = x_d.max() - x_d.min()
    assert m["e_rms_pp"] == pytest.approx(0.3 / span * 100) and m["e_max_pp"] == pytest.approx(0.3 / span * 100)
    assert span == pytest.approx(20.0, rel=1e-6) and m["e_rms_pp"] == pytest.approx(1.5, rel=1e-5)
    assert m["e_rms_window"] == pytest.approx(0.3) and m["e_max_window"] == pytest.approx(0.3)
    x = x_d.copy()
    x[:500] += 2.0                                           # outside the window: only the whole run sees it
    x[1000] += 0.5
    m = metrics.tracking_metrics(x, x_d, window)
    assert m["e_max"] == pytest.approx(2.0) and m["e_max_window"] == pytest.approx(0.5)
    assert m["e_rms_window"] == pytest.approx(0.5 / math.sqrt(1000))
    assert "e_rms_window" not in metrics.tracking_metrics(x, x_d)
    assert math.isnan(metrics.tracking_metrics(x_d + 1, np.zeros_like(x_d) + 5)["e_rms_pp"])   # no peak-to-peak


def test_the_papers_metrics_are_what_they_were():
    rng = np.random.default_rng(3)
    x_d = np.cumsum(rng.normal(size=5000))
    x = x_d + rng.normal(scale=0.1, size=5000)
    e = x - x_d
    mask = np.abs(x_d) >= metrics.RAVER_FLOOR * np.max(np.abs(x_d))
    m = metrics.run_metrics(SINGLE, x, x_d, np.ones(5000, bool))
    assert m["e_max"] == float(np.max(np.abs(e))) and m["e_rms"] == float(np.sqrt(np.mean(e ** 2)))
    assert m["e_raver"] == float(np.mean(np.abs(e[mask]) / np.abs(x_d[mask])) * 100)
    assert list(m)[:3] == ["e_max", "e_rms", "e_raver"]


def test_older_metrics_without_the_quoted_ones_read_and_write_back_as_they_were():
    old = {"e_max": 1.0, "e_rms": 0.5, "e_raver": 3.0, "e_max_true": 0.9, "e_rms_true": 0.4, "e_raver_true": 2.0}
    it = IterationMetrics.from_json(old)
    assert it.quoted == {} and it.to_json() == old
    new = {"e_max": 1.0, "e_rms": 0.5, "e_raver": 3.0, "e_rms_pp": 2.5, "e_max_pp": None, "e_rms_window": 0.1,
           "e_max_window": 0.2}
    assert IterationMetrics.from_json(new).to_json() == new


# ---- runs on the bundled stage ----

def _run(tmp, kind, wave, methods, iterations=3):
    from reflearn.master import run_scenario
    path = tmp / f"{kind}.toml"
    lines = ["[run]", f'name = "{kind}"', f"iterations = {iterations}", f'out = "{tmp / kind}"', "[trajectory]",
             f'kind = "{kind}"', "wave = { " + ", ".join(f"{k} = {json.dumps(v)}" for k, v in wave.items()) + " }"]
    for m in methods:
        lines += ["[[method]]"] + [f"{k} = {json.dumps(v)}" for k, v in m.items()]
    path.write_text("\n".join(lines) + "\n")
    root = run_scenario(scenario.load(path), file=path, quiet=True)
    return json.loads((root / "metrics.json").read_text()), (root / "report.md").read_text()


def test_a_sine_run_on_the_bundled_stage_learns_and_reports_its_share_of_the_peak_to_peak(fmus, tmp_path):
    data, report = _run(tmp_path, "sine", {"frequency": 100.0, "amplitude": 10.0, "periods": 10},
                        [{"name": "PID"}, {"name": "RBFNN", "learner": "rbfnn"}])
    pid, rbf = data["methods"]["PID"]["iterations"], data["methods"]["RBFNN"]["iterations"]
    assert pid[0]["e_rms"] > 3.0                           # 100 Hz is at the loop's bandwidth: a large lag
    assert rbf[-1]["e_rms"] < 0.3 * rbf[0]["e_rms"]
    for it in pid + rbf:
        assert it["e_rms_pp"] == pytest.approx(it["e_rms"] / 20.0 * 100, rel=1e-9)
        assert "e_rms_window" not in it                    # a sine has no scan window
    assert "| RBFNN e_rms_pp |" in report and "e_rms_window" not in report


def test_a_run_of_a_triangle_reports_the_error_in_its_scan_window(fmus, tmp_path):
    data, report = _run(tmp_path, "triangle", {"frequency": 20.0, "amplitude": 10.0, "offset": 25.0, "periods": 4},
                        [{"name": "RBFNN", "learner": "rbfnn"}])
    its = data["methods"]["RBFNN"]["iterations"]
    assert all(0 < it["e_max_window"] <= it["e_max"] and it["e_rms_window"] > 0 for it in its)
    assert its[-1]["e_rms_window"] < its[0]["e_rms_window"]
    assert "| RBFNN e_rms_window |" in report and "over the scan window" in report


# ---- identify on a resonant loop ----

def test_identify_reports_the_bandwidth_and_peak_of_a_loop_with_a_resonance(fmus, tmp_path, capsys):
    """The stiffer servo (Ki = 3000) peaks far above DC near 1.8 kHz: the bandwidth is the first -3 dB
    crossing from DC (it was nan: the peak is more than 20 dB above DC), the peak reported with it."""
    from reflearn.cli import main
    path = tmp_path / "ki.toml"
    path.write_text('[run]\nname = "ki"\n[plant]\nparameters = { Ki = 3000.0 }\n[identify]\nduration = 1.0\n')
    assert main(["identify", str(path), "--out", str(tmp_path / "ident"), "--no-plot"]) == 0
    out = capsys.readouterr().out
    s = json.loads((tmp_path / "ident" / "identify.json").read_text())["channels"]["x_r"]
    assert 300.0 < s["bandwidth_hz"] < 700.0 and 1700.0 < s["peak_hz"] < 1950.0 and s["peak_db"] > 15.0
    line = next(l for l in out.splitlines() if l.startswith("x_r -> x"))
    assert f"bandwidth {s['bandwidth_hz']:.1f} Hz" in line and f"peak {s['peak_db']:+.1f} dB above DC at" in line
    assert "nan" not in line
    u_ff = next(l for l in out.splitlines() if l.startswith("u_ff -> x"))
    assert "bandwidth nan Hz" in u_ff and " um/V at " in u_ff          # no DC: its peak as |G|


def test_a_second_order_loop_has_its_bandwidth_and_its_peak():
    from reflearn.ident.model import FirModel
    # a second-order loop of 100 Hz sampled at 1 ms (a coarse grid: the 0.5 Hz one stays cheap), damping 0.7
    # (no peaking) and 0.05 (+20 dB)
    dt, out, h = 1e-3, {}, None
    for zeta in (0.7, 0.05):
        w0, t = 2 * np.pi * 100.0, np.arange(300) * 1e-3
        wd = w0 * math.sqrt(1 - zeta ** 2)
        h = np.exp(-zeta * w0 * t) * np.sin(wd * t)
        out[zeta] = FirModel(h / h.sum(), dt)
    calm, sharp = out[0.7], out[0.05]
    assert calm.passes_dc() and sharp.passes_dc()
    assert calm.peak()[2] < 0.5 and 80.0 < calm.bandwidth() < 130.0
    f, gain, height = sharp.peak()
    assert f == pytest.approx(100.0, abs=5.0) and height == pytest.approx(20 * math.log10(1 / (2 * 0.05)), abs=1.5)
    assert sharp.bandwidth() > 1.3 * f       # beyond the peak: |G| falls below -3 dB at about 1.55 f0 (continuous)
    integrating = FirModel(np.diff(np.concatenate([[0.0], h / h.sum()])), dt)     # no DC: (1 - z^-1) G
    assert not integrating.passes_dc() and math.isnan(integrating.bandwidth()) and math.isnan(integrating.peak()[2])


def test_hybrid_with_its_reference_band_limited_is_no_worse_than_the_rbfnn_alone(fmus, tmp_path, monkeypatch):
    """Why Hybrid stalled above the online RBFNN on a 100 Hz sine: the DNN's reference carries content above the
    RBFNN's error filter (300 Hz), which the learner never corrects. generator_options.band = 300 keeps only
    the DNN's departure from x_d below it (scenarios/sine_100hz.toml): Hybrid then follows the RBFNN."""
    from pathlib import Path
    from reflearn import scenario as scenarios
    from reflearn.master import run_scenario
    REPO = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(tmp_path)
    short = ["run.iterations=10", "dnn.train_seeds=[1, 2]", "dnn.train_duration=1.0", "dnn.epochs=10",
             "dnn.patience=5"]
    e = {}
    for band in (0.0, 300.0):
        resolved = scenarios.load(REPO / "scenarios" / "sine_100hz.toml",
                                  short + [f'run.out="{tmp_path / str(band)}"', f"method[2].generator_options={{band={band}}}"])
        root = run_scenario(resolved, quiet=True)
        m = json.loads((root / "metrics.json").read_text())["methods"]
        e[band] = {n: [it["e_rms"] for it in m[n]["iterations"]] for n in ("Online-RBFNN", "Hybrid")}
    rbfnn = e[300.0]["Online-RBFNN"]
    ratios = [h / r for h, r in zip(e[300.0]["Hybrid"], rbfnn)]
    assert max(ratios) <= 1.08, (ratios, e)      # measured: 0.94 at first, 1.051 at worst (iteration 8-10)
    assert e[0.0]["Hybrid"][-1] > 1.2 * e[300.0]["Hybrid"][-1], e      # the stall, without the band


def test_a_steady_wave_is_its_periods_alone_and_repeats_seamlessly():
    """steady = true: no rest, ramp or approach; the next period's first sample follows the last as within
    the wave, and the scan window is the lines' middle; a length off the sample grid is refused by name."""
    w = waves.wave("triangle", {"frequency": 100.0, "amplitude": 10.0, "periods": 2, "steady": True}, 1e-4)
    assert len(w.x) == 200 and w.x[0] == pytest.approx(0.0) and w.moving == slice(0, 200)
    one = waves.wave("triangle", {"frequency": 100.0, "amplitude": 10.0, "periods": 1, "steady": True}, 1e-4)
    assert np.allclose(w.x[100:], one.x) and np.allclose(w.x[:100], one.x)
    step = np.max(np.abs(np.diff(w.x)))
    assert abs(w.x[0] - w.x[-1]) <= step + 1e-12 and w.x.max() == pytest.approx(20.0, abs=0.05)
    assert w.window is not None and 0.3 < w.window.mean() < 0.9
    with pytest.raises(waves.WaveError, match="steady") as e:
        waves.wave("sine", {"frequency": 300.0, "periods": 1, "steady": True}, 1e-4)      # 33.3 samples
    assert e.value.param == "steady"
    with pytest.raises(waves.WaveError, match="steady"):
        waves.spec("sine", {"steady": 1})
    for params, key in (({"periods": 2, "ramp": 0.01}, "ramp"), ({"duration": 0.0125}, "duration"),
                        ({"periods": 1.5}, "periods")):
        with pytest.raises(waves.WaveError) as e:
            waves.check("sine", {"frequency": 100.0, "steady": True, **params})
        assert e.value.param == key
    with pytest.raises(waves.WaveError, match="a chirp does not repeat"):
        waves.check("chirp", {"steady": True})
