"""Cross-axis identification (ident.coupled) and cross-axis norm-optimal ILC (learn.ilc_cross) on the
real bundled XYStage FMU (fmus/XYStage), with its sensor noise on and a fresh noise seed per run.

The servos are closed loop, so the static cross gain of the identified loop is near 0 (each axis's
integrator rejects a static coupling); the coupling shows around the servo bandwidth (about 130 Hz),
and with the four coupling parameters 0 it is gone there (only the fit's noise is left)."""

import dataclasses

import numpy as np
import pytest

from reflearn import scans
from reflearn.axes import XY
from reflearn.fmi.component import FmuComponent, VariableMap
from reflearn.ident.coupled import FILE, CoupledModel, identify_coupled
from reflearn.ident.model import load_model
from reflearn.signals import zero_phase_lowpass
from reflearn.learn.ilc_cross import CrossAxisIlcLearner
from reflearn.learn.ilc_norm_optimal import NormOptimalIlcLearner
from reflearn.roles import Command, IterationRecord
from reflearn.scenario import IdentifySpec

from reflearn.fmi import build as fmubuild

DECOUPLED = {"k_xy": 0.0, "k_yx": 0.0, "m_xy": 0.0, "m_yx": 0.0}
BAND = np.arange(50.0, 301.0, 5.0)          # [Hz] around the servos' bandwidth
ITERATIONS = 10


def _plant(parameters):
    return FmuComponent(fmubuild.bundled_fmu("XYStage", 2), VariableMap(), parameters=parameters,
                        inputs=XY.inputs(), outputs=XY.run_outputs(), required=XY.required())


@pytest.fixture(scope="module")
def plants():
    out = {"coupled": _plant({}), "decoupled": _plant(DECOUPLED)}
    yield out
    for p in out.values():
        p.close()


@pytest.fixture(scope="module")
def identified(plants, tmp_path_factory):
    """{name: (model, folder)} identified on the working range 0-60 um of the raster."""
    out = {}
    for name, plant in plants.items():
        folder = tmp_path_factory.mktemp(f"coupled-{name}")
        out[name] = identify_coupled(plant, XY, IdentifySpec(), 0.0, 60.0, 1500.0, folder), folder
    return out


def _band_gain(model):
    """Mean |G| over BAND: (2, 2), [i, j] reference j -> position i."""
    return np.abs(model.response(BAND)).mean(axis=0)


def test_identification_recovers_the_coupling(identified):
    coupled, _ = identified["coupled"]
    decoupled, _ = identified["decoupled"]
    for model in (coupled, decoupled):
        ch = model.summary()["channels"]
        assert ch["x_r_to_x"]["dc_gain"] == pytest.approx(1.0, abs=0.02)
        assert ch["y_r_to_y"]["dc_gain"] == pytest.approx(1.0, abs=0.02)
        # a static coupling is rejected by the other axis's integrator
        assert abs(ch["y_r_to_x"]["dc_gain"]) < 2e-3 and abs(ch["x_r_to_y"]["dc_gain"]) < 2e-3
    g, g0 = _band_gain(coupled), _band_gain(decoupled)
    # measured: y_r -> x 0.0088, x_r -> y 0.013 (k_yx 0.03 > k_xy 0.02); decoupled about 1.3e-4
    assert 0.004 < g[0, 1] < 0.02 and 0.006 < g[1, 0] < 0.03
    assert g[1, 0] > 1.2 * g[0, 1]
    assert g0[0, 1] < 1e-3 and g0[1, 0] < 1e-3
    assert g0[0, 1] < g[0, 1] / 20 and g0[1, 0] < g[1, 0] / 20
    # the diagonal is each axis's own loop: the coupling hardly changes it
    assert np.allclose(g[[0, 1], [0, 1]], g0[[0, 1], [0, 1]], rtol=0.01)


def test_the_folder_round_trips_and_each_channel_is_a_fir_model(identified):
    model, folder = identified["coupled"]
    again = CoupledModel.load(folder)
    assert again.axes == ("x", "y") and CoupledModel.load(folder / FILE).axes == ("x", "y")
    for i in range(2):
        for j in range(2):
            assert np.array_equal(again.channels[i][j].taps, model.channels[i][j].taps)
    single = load_model(folder / "y_r_to_x")
    assert (single.input, single.output) == ("y_r", "x")
    assert np.array_equal(single.taps, model.channels[0][1].taps)
    assert again.summary()["channels"]["x_r_to_y"]["dc_gain"] == model.summary()["channels"]["x_r_to_y"]["dc_gain"]
    assert again.summary()["channels"].keys() == {"x_r_to_x", "y_r_to_x", "x_r_to_y", "y_r_to_y"}


def test_the_block_operator_is_the_model_and_its_adjoint(identified):
    model, _ = identified["coupled"]
    rng = np.random.default_rng(0)
    n = 3000
    u, y = rng.standard_normal((n, 2)), rng.standard_normal((n, 2))
    lifted = model.lifted(n)
    u0 = np.vstack([np.zeros((1, 2)), u[1:]])              # from rest at 0, as predict takes it
    assert np.allclose(lifted.apply(u0), model.predict(u0), atol=1e-10)
    assert np.dot(lifted.apply(u).ravel(), y.ravel()) == pytest.approx(np.dot(u.ravel(), lifted.adjoint(y).ravel()))
    d = lifted.solve(y, 0.05, rtol=1e-10)
    assert np.allclose(lifted.adjoint(lifted.apply(d)) + 0.05 * d, y, atol=1e-7)


def test_q_filters_each_axis_in_time():
    x = np.random.default_rng(1).standard_normal((2000, 2))
    both = zero_phase_lowpass(x, 500.0, 1e-4, axis=0)
    assert np.allclose(both[:, 1], zero_phase_lowpass(x[:, 1], 500.0, 1e-4))


def _contour(x, x_d):
    e = x - x_d
    return float(np.sqrt(np.mean(np.sum(e ** 2, axis=1)))), float(np.max(np.hypot(e[:, 0], e[:, 1])))


def _run(plant, x_r, seed):
    out = plant.simulate({"x_r": x_r[:, 0], "y_r": x_r[:, 1]}, overrides={"noise_seed": seed})
    return np.column_stack([out["x"], out["y"]])


def _learn_cross(plant, model, t, x_d):
    learner = CrossAxisIlcLearner(plant.step, model)
    cmd = learner.start(t, x_d, Command(x_d.copy()))
    rows = []
    for j in range(1, ITERATIONS + 1):
        x = _run(plant, cmd.x_r, j)
        rows.append(_contour(x, x_d))
        cmd = learner.update(IterationRecord(j, t, x_d, cmd.x_r, None, x, {"e_rms": rows[-1][0]}))
    return learner, rows


def _learn_per_axis(plant, model, t, x_d):
    """One single-axis NormOptimalIlcLearner per axis with that axis's own channel only (relabelled
    x_r -> x: each sees its axis as a single-axis run), the other axis's motion a disturbance to it."""
    learners = [NormOptimalIlcLearner(plant.step, dataclasses.replace(g, input="x_r", output="x"), s=0.05,
                                      q_cutoff=1000.0) for g in model.diagonal()]     # the cross learner's defaults
    cmds = [l.start(t, x_d[:, i], Command(x_d[:, i].copy())) for i, l in enumerate(learners)]
    rows = []
    for j in range(1, ITERATIONS + 1):
        x_r = np.column_stack([c.x_r for c in cmds])
        x = _run(plant, x_r, j)
        rows.append(_contour(x, x_d))
        cmds = [l.update(IterationRecord(j, t, x_d[:, i], x_r[:, i], None, x[:, i],
                                         {"e_rms": float(np.sqrt(np.mean((x[:, i] - x_d[:, i]) ** 2)))}))
                for i, l in enumerate(learners)]
    return learners, rows


def test_cross_axis_ilc_on_the_raster_against_per_axis_ilc(plants, identified):
    plant, (model, folder) = plants["coupled"], identified["coupled"]
    noise = [float(plant.variables[f"noise_rms_{a}"].start) for a in XY.names]
    assert min(noise) > 0                                  # the comparison runs with the FMU's noise
    floor = float(np.sqrt(np.sum(np.square(noise))))       # contour rms of the noise alone
    t, x_d = scans.raster()
    cross, rows = _learn_cross(plant, folder, t, x_d)      # the model from its folder
    _, axis_rows = _learn_per_axis(plant, model, t, x_d)
    print(f"\nnoise floor (contour) {floor * 1e3:.2f} nm")
    for j in (1, 3, 10):
        (c, cm), (a, am) = rows[j - 1], axis_rows[j - 1]
        print(f"iteration {j}: cross e_rms {c * 1e3:.2f} nm e_max {cm * 1e3:.2f} nm; "
              f"per-axis e_rms {a * 1e3:.2f} nm e_max {am * 1e3:.2f} nm")
    first, last = rows[0][0], rows[-1][0]
    assert first > 1.0                                     # the PID alone: about 1.9 um
    assert last < first / 300 and last < 2 * floor         # measured: 1922 nm -> 3.0 nm, floor 2.8 nm
    assert axis_rows[-1][0] < first / 300 and axis_rows[-1][0] < 2 * floor
    for (c, _), (a, _) in zip(rows, axis_rows):
        assert c <= 1.03 * a                               # never worse than the per-axis learners
    conv = cross.convergence()
    assert conv["predicted"] == "converges" and conv["max_factor"] < 0.9


def test_state_is_a_snapshot_and_restores_the_learner(identified):
    model, _ = identified["coupled"]
    n = 2000
    t = np.arange(n) * model.sample_time
    x_d = np.column_stack([np.linspace(0, 10, n), np.linspace(0, 5, n)])
    learner = CrossAxisIlcLearner(model.sample_time, model)
    learner.start(t, x_d, Command(x_d.copy()))
    x = x_d + 0.1 * np.sin(np.arange(n) / 50.0)[:, None] * np.array([1.0, -1.0])
    learner.update(IterationRecord(1, t, x_d, x_d, None, x, {"e_rms": 0.1}))
    snap = learner.state()
    kept = snap["correction"].copy()
    nxt = learner.update(IterationRecord(2, t, x_d, x_d, None, x, {"e_rms": 0.09}))
    assert np.array_equal(snap["correction"], kept)        # the snapshot did not move with the learner
    other = CrossAxisIlcLearner(model.sample_time, model)
    other.set_state(snap)
    again = other.update(IterationRecord(2, t, x_d, x_d, None, x, {"e_rms": 0.09}))
    assert np.allclose(again.x_r, nxt.x_r) and again.x_r.shape == (n, 2)


def test_shapes_and_models_are_checked(identified):
    model, _ = identified["coupled"]
    n = 100
    t = np.arange(n) * model.sample_time
    with pytest.raises(ValueError, match="need"):
        CrossAxisIlcLearner(model.sample_time, model).start(t, np.zeros(n), Command(np.zeros(n)))
    with pytest.raises(ValueError, match="CoupledModel"):
        CrossAxisIlcLearner(model.sample_time, model.channels[0][0])
    with pytest.raises(ValueError, match="sample time"):
        CrossAxisIlcLearner(2 * model.sample_time, model)


def test_both_axes_signals_are_scaled_from_a_declared_unit():
    """fmi.component knows the unit of each XY signal: an FMU declaring y in nm or u_ff_y in mV is scaled."""
    from reflearn.fmi.component import unit_scale
    assert unit_scale("y", "nm", "F", "y") == pytest.approx(1000.0)
    assert unit_scale("y_r", "um", "F", "y_r") == 1.0
    assert unit_scale("u_ff_y", "mV", "F", "u_ff_y") == pytest.approx(1000.0)


def test_predicted_convergence_of_a_decoupled_model_is_the_worse_axis(identified):
    """With the cross channels zeroed, the spectral radius of Q (I - L G - leak) is the larger of the two
    per-axis factors |Q (1 - L G - leak)| (r > 0 exercises the leak)."""
    model, _ = identified["coupled"]
    diag = model.diagonal()
    zero = [[diag[0], dataclasses.replace(model.channels[0][1], taps=0 * model.channels[0][1].taps)],
            [dataclasses.replace(model.channels[1][0], taps=0 * model.channels[1][0].taps), diag[1]]]
    cross = CrossAxisIlcLearner(model.sample_time, CoupledModel(model.axes, zero), s=0.05, r=0.01)
    per_axis = [NormOptimalIlcLearner(model.sample_time, dataclasses.replace(g, input="x_r", output="x"), s=0.05,
                                      r=0.01, q_cutoff=1000.0).convergence()["factor"] for g in diag]
    assert np.allclose(cross.convergence()["factor"], np.maximum(*per_axis), rtol=1e-9)
    # the coupled learner predicted on the coupled model converges, as on the raster
    assert CrossAxisIlcLearner(model.sample_time, model).convergence(model)["predicted"] == "converges"
