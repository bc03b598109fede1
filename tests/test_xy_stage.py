"""The bundled XYStage FMUs (fmus/XYStage), driven for real through fmpy, and the scan trajectories
(reflearn.scans): each axis is PiezoStage when decoupled, the coupling shows on the other axis at the
size fmus/XYStage/README.md documents, the FMU state round-trips, and the scans keep their limits."""

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from reflearn import scans
from reflearn.fmi import build as fmubuild

from conftest import WIN64, FmuStepper, fmi_names, fmpy_start_error, rebuilt_with_fmpy, step_fmu, win64_dll_dump

TS = 1e-4
DECOUPLED = {"k_xy": 0.0, "k_yx": 0.0, "m_xy": 0.0, "m_yx": 0.0}
QUIET = {"noise_rms_x": 0.0, "noise_rms_y": 0.0}
OPEN_LOOP = {"controller_x": 3, "controller_y": 3, **QUIET}
# the defaults of fmus/XYStage/model.toml (documented in its README)
K_XY, K_YX, M_XY, M_YX = 0.02, 0.03, 0.02, 0.03
M_X, B_X, K_X = 6.332573977646111e-09, 7.957747154594768e-06, 1.0
M_Y, B_Y = 1.1257909293593087e-08, 1.0610329539459688e-05
XY_OUT = ["x", "y", "x_true", "y_true", "u_x", "u_y"]
PZ_OUT = ["x", "x_true", "u"]


@pytest.fixture(scope="module")
def xy(fmus):
    """The real built XYStage FMUs {2: path, 3: path} (built with the others by the fmus fixture)."""
    return {v: fmubuild.fmu_path("XYStage", v) for v in (2, 3)}


def test_is_built_by_reflearn_build_with_sources():
    assert fmubuild.FMU_SOURCE_DIR / "XYStage" in fmubuild.model_folders()
    spec = fmubuild.load_spec(fmubuild.FMU_SOURCE_DIR / "XYStage")
    assert spec.common == ["piezo_axis.h"]
    assert fmubuild.load_spec(fmubuild.FMU_SOURCE_DIR / "PiezoStage").common == ["piezo_axis.h"]


@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_validate_and_the_interface(xy, version):
    import zipfile
    assert validate_fmu(str(xy[version])) == []
    md = read_model_description(str(xy[version]))
    by = {v.causality: set() for v in md.modelVariables}
    for v in md.modelVariables:
        by[v.causality].add(v.name)
    assert by["input"] == {"x_r", "y_r", "u_ff_x", "u_ff_y", "d_x", "d_y"}
    assert by["output"] == {"x", "y", "x_true", "y_true", "u_x", "u_y"}
    assert {"k_xy", "k_yx", "m_xy", "m_yx", "Ts", "n_sub", "noise_seed", "Kp_x", "Kp_y", "m_y", "controller_y"} <= by["parameter"]
    assert all(u.dependencies == [] for u in md.outputs)          # no direct feedthrough, as PiezoStage
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    with zipfile.ZipFile(xy[version]) as z:
        assert {"sources/model.c", "sources/piezo_axis.h", "sources/instance.c"} <= set(z.namelist())


def _inputs(seed=11, duration=0.3):
    t, d = scans.random_nurbs_2d(scans.Nurbs2DSpec(seed=seed, duration=duration))
    u = 0.5 * np.sin(2 * np.pi * 30 * t)
    return d, {"x_r": d[:, 0], "y_r": d[:, 1], "u_ff_x": u, "u_ff_y": -u, "d_x": 0.1 * u, "d_y": 0.2 * u}


AXIS_CASES = {   # per-axis parameters given to XYStage as NAME_x / NAME_y and to PiezoStage as NAME
    "defaults": ({}, {"m": M_Y, "b": B_Y}),
    "other-laws": ({"delay_samples": 3, "Kd": 1e-6, "quant_step": 0.01, "dist_amp": 3.0, "dist_freq": 300.0},
                   {"m": M_Y, "b": B_Y, "controller": 1, "delay_samples": 0, "sensor_gain": 1.05, "creep_ratio": 0.05}),
    "ladrc-none": ({"controller": 2, "ladrc_b0": 30000.0, "bw_gamma": -0.002},
                   {"m": M_Y, "b": B_Y, "k": 1.2, "controller": 3, "u_max": 100.0}),
}


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("case", AXIS_CASES.values(), ids=AXIS_CASES.keys())
def test_decoupled_axes_are_piezo_stage_bit_for_bit(fmus, xy, version, case):
    """With the four coupling parameters 0, X is PiezoStage with X's parameters (noise included, same
    noise_seed) and Y is PiezoStage with Y's parameters (noise off: Y's noise is another stream)."""
    px, py = case
    d, inputs = _inputs()
    params = {**DECOUPLED, **{f"{k}_x": v for k, v in px.items()}, **{f"{k}_y": v for k, v in py.items()},
              "noise_rms_y": 0.0, "noise_seed": 5}
    out = step_fmu(xy[version], inputs, XY_OUT, params)
    pz_x = step_fmu(fmus[version], {"x_r": inputs["x_r"], "u_ff": inputs["u_ff_x"], "d": inputs["d_x"]}, PZ_OUT,
                    {**px, "noise_seed": 5})
    pz_y = step_fmu(fmus[version], {"x_r": inputs["y_r"], "u_ff": inputs["u_ff_y"], "d": inputs["d_y"]}, PZ_OUT,
                    {**py, "noise_rms": 0.0})
    for axis, pz in (("x", pz_x), ("y", pz_y)):
        assert np.array_equal(out[axis], pz["x"]), axis
        assert np.array_equal(out[f"{axis}_true"], pz["x_true"]), axis
        assert np.array_equal(out[f"u_{axis}"], pz["u"]), axis
    assert np.std(out["x"] - out["x_true"]) > 0.001            # X's noise was on
    assert np.ptp(out["x_true"]) > 1                              # X moved (all cases have a servo on X)


def test_each_axis_has_its_own_noise(xy):
    n = 20000
    out = step_fmu(xy[2], {"x_r": np.zeros(n)}, XY_OUT, {**OPEN_LOOP, "noise_rms_x": 0.002, "noise_rms_y": 0.01})
    nx, ny = out["x"] - out["x_true"], out["y"] - out["y_true"]
    assert abs(np.std(nx) / 0.002 - 1) < 0.03 and abs(np.std(ny) / 0.01 - 1) < 0.03
    assert abs(np.corrcoef(nx, ny)[0, 1]) < 0.03
    again = step_fmu(xy[2], {"x_r": np.zeros(n)}, XY_OUT, {**OPEN_LOOP, "noise_rms_x": 0.002, "noise_rms_y": 0.01})
    assert np.array_equal(out["y"], again["y"])
    other = step_fmu(xy[2], {"x_r": np.zeros(n)}, XY_OUT, {**OPEN_LOOP, "noise_rms_y": 0.01, "noise_seed": 2})
    assert not np.array_equal(out["y"], other["y"])


def test_fmi2_and_fmi3_agree_coupled(xy):
    _, inputs = _inputs(seed=12)
    a, b = step_fmu(xy[2], inputs, XY_OUT), step_fmu(xy[3], inputs, XY_OUT)
    for name in XY_OUT:
        assert np.array_equal(a[name], b[name]), name


def test_static_stiffness_coupling_is_k_xy_and_k_yx(xy):
    """Open loop, one axis driven: at rest the other sits at k_xy y (k_yx x), whatever the hysteresis
    and creep of the driven one."""
    n = 3000
    drive_y = step_fmu(xy[2], {"u_ff_y": np.full(n, 40.0)}, XY_OUT, OPEN_LOOP)
    assert drive_y["y_true"][-1] > 25
    assert drive_y["x_true"][-1] / drive_y["y_true"][-1] == pytest.approx(K_XY, rel=1e-5)
    drive_x = step_fmu(xy[2], {"u_ff_x": np.full(n, 40.0)}, XY_OUT, OPEN_LOOP)
    assert drive_x["y_true"][-1] / drive_x["x_true"][-1] == pytest.approx(K_YX, rel=1e-5)
    off = step_fmu(xy[2], {"u_ff_y": np.full(n, 40.0)}, XY_OUT, {**OPEN_LOOP, **DECOUPLED})
    assert np.all(off["x_true"] == 0.0)


def _ratio_x_over_y(xy, f, params):
    """Open loop, Y driven by a sine of frequency f (no hysteresis): x/y as a complex amplitude ratio at f."""
    t = np.arange(1, 4001) * TS
    out = step_fmu(xy[2], {"u_ff_y": 10 * np.sin(2 * np.pi * f * t)}, XY_OUT, {**OPEN_LOOP, "bw_Ad_y": 0.0, **params})
    sel = t >= 0.1                                   # past the transient: a whole number of periods of f
    ph = np.exp(-2j * np.pi * f * t[sel])
    return np.sum(out["x_true"][sel] * ph) / np.sum(out["y_true"][sel] * ph)


@pytest.mark.parametrize("f", [200.0, 1000.0])
def test_dynamic_coupling_follows_the_documented_transfer(xy, f):
    """x/y = (w_x^2 k_xy - m_xy w^2) / (w_x^2 - w^2 + j w b_x/m_x) with w_x^2 = k_x/m_x (README): the
    inertial term alone, and both."""
    w, wx2 = 2 * np.pi * f, K_X / M_X
    den = wx2 - w ** 2 + 1j * w * B_X / M_X
    for params, num in (({"k_xy": 0.0, "k_yx": 0.0}, -M_XY * w ** 2), ({}, wx2 * K_XY - M_XY * w ** 2)):
        r, h = _ratio_x_over_y(xy, f, params), num / den
        assert abs(r / h - 1) < 0.02, (params, r, h)


def test_closed_loop_coupling_on_the_raster(xy):
    """The must-show raster through both PID servos: X's lines move Y by 0.13 um at most, 0.067 um rms
    (k_yx x, held down by Y's servo; README), and twice the coupling moves it twice as far (least squares;
    the maximum grows less, through Y's hysteresis)."""
    t, d = scans.raster()
    inputs = {"x_r": d[:, 0], "y_r": d[:, 1]}
    base = step_fmu(xy[2], inputs, ["x_true", "y_true"], {**QUIET, **DECOUPLED})
    coupled = step_fmu(xy[2], inputs, ["x_true", "y_true"], QUIET)
    double = step_fmu(xy[2], inputs, ["x_true", "y_true"],
                      {**QUIET, "k_xy": 2 * K_XY, "k_yx": 2 * K_YX, "m_xy": 2 * M_XY, "m_yx": 2 * M_YX})
    e1, e2 = coupled["y_true"] - base["y_true"], double["y_true"] - base["y_true"]
    assert 0.08 < np.max(np.abs(e1)) < 0.2 and 0.04 < np.sqrt(np.mean(e1 ** 2)) < 0.1
    assert np.dot(e2, e1) / np.dot(e1, e1) == pytest.approx(2.0, rel=0.03)
    assert 0.005 < np.max(np.abs(coupled["x_true"] - base["x_true"])) < np.max(np.abs(e1))   # y moves slowly


@pytest.mark.parametrize("version", [2, 3])
def test_get_set_and_serialize_state_bit_identical(xy, version):
    """The master's checkpoints: a state taken mid-run, restored (directly and serialised), gives the same
    run bit for bit, noise and coupling included."""
    _, inputs = _inputs(seed=13, duration=0.5)
    first = {k: v[1000:1300] for k, v in inputs.items()}     # moving, not resting
    rest = {k: v[1300:1600] for k, v in inputs.items()}
    s = FmuStepper(xy[version], {"controller_y": 2, "ladrc_b0_y": 30000.0},
                   {k: v[0] for k, v in first.items()})
    try:
        s.run(first, XY_OUT)
        state = s.get_state()
        blob = s.serialize(state)
        a = s.run(rest, XY_OUT)
        s.set_state(state, 300)
        b = s.run(rest, XY_OUT)
        restored = s.deserialize(blob)
        s.set_state(restored, 300)
        c = s.run(rest, XY_OUT)
        s.free_state(state)
        s.free_state(restored)
    finally:
        s.close()
    for name in XY_OUT:
        assert np.array_equal(a[name], b[name]) and np.array_equal(a[name], c[name]), name
    assert np.std(a["y"] - a["y_true"]) > 0.001


def test_axis_parameter_errors_name_the_axis(xy):
    assert "u_min_y must be below u_max_y" in fmpy_start_error(xy[2], {"u_min_y": 200.0})


@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_compile_rebuild_gives_the_same_result(xy, tmp_path, version):
    """The sources in the FMU (model.c, piezo_axis.h, the FMI plumbing) rebuild it with fmpy compile."""
    rebuilt = rebuilt_with_fmpy(xy[version], tmp_path, f"rebuilt{version}")
    _, inputs = _inputs(seed=14, duration=0.3)
    a, b = step_fmu(xy[version], inputs, XY_OUT), step_fmu(rebuilt, inputs, XY_OUT)
    for name in XY_OUT:
        assert np.array_equal(a[name], b[name]), name


@pytest.mark.parametrize("version,folder", WIN64)
def test_win64_binaries_export_the_fmi_functions(xy, tmp_path, version, folder):
    dump = win64_dll_dump(xy[version], folder, "XYStage", tmp_path)
    for name in fmi_names(version, ("Instantiate", "DoStep", "FreeInstance", "GetFMUState" if version == 3 else "GetFMUstate")):
        assert name in dump, name


def test_pid_on_the_must_show_raster(xy):
    """The baseline of issue 18: the raster of 20 lines at 10 Hz over 60 x 60 um through both PID servos
    (noise on), contour error |(x, y) - (x_d, y_d)| of the order of the single axis' NURBS error."""
    t, d = scans.raster()
    out = step_fmu(xy[2], {"x_r": d[:, 0], "y_r": d[:, 1]}, ["x", "y"])
    # outputs after the step from t_k are at t_{k+1}
    contour = np.hypot(out["x"][:-1] - d[1:, 0], out["y"][:-1] - d[1:, 1])
    e_rms, e_max = np.sqrt(np.mean(contour ** 2)), np.max(contour)
    assert 1.0 < e_rms < 3.0 and 1.5 < e_max < 4.0, (e_rms, e_max)


# ---- scans ----

RASTER = scans.RasterSpec(line_rate=10.0, lines=20, x_range=(0.0, 60.0), y_range=(0.0, 60.0), sample_time=1e-4)


def test_raster_must_show_case_shape():
    t, xy_d = scans.raster(RASTER)
    x, y = xy_d[:, 0], xy_d[:, 1]
    assert xy_d.shape == (len(t), 2) and np.allclose(np.diff(t), 1e-4)
    assert x.min() == 0.0 and abs(x.max() - 60.0) < 1e-3 and y.min() == 0.0 and y.max() == 60.0
    # 20 lines: 20 turn-arounds at x = 60, one line period (1 / line rate) apart
    peaks = np.flatnonzero((x[1:-1] > x[:-2]) & (x[1:-1] >= x[2:]) & (x[1:-1] > 59.0)) + 1
    assert len(peaks) == 20
    assert np.allclose(np.diff(t[peaks]), 0.1, atol=1.5e-4)
    # the traces: x at constant speed, one y per line, 20 levels 60/19 um apart
    starts = scans.raster_lines(RASTER)
    assert len(starts) == 20 and np.allclose(np.diff(starts), 0.1)
    levels = [y[int(round(s / 1e-4)) + 5] for s in starts]
    assert np.allclose(levels, np.linspace(0, 60, 20))
    v = np.diff(x) / 1e-4
    k0 = int(round(starts[3] / 1e-4))
    assert np.ptp(v[k0 + 5:k0 + 300]) < 1e-6 and v[k0 + 5] > 1000     # straight: 1294 um/s
    # at rest at the start (0, 0) and the end (0, 60); within the limits
    n_rest = int(round(RASTER.rest / 1e-4))
    assert np.all(xy_d[:n_rest] == 0.0) and np.all(xy_d[-n_rest:] == [0.0, 60.0])
    lim = scans.ScanLimits()
    assert np.max(np.abs(v)) <= lim.max_speed and np.max(np.abs(np.diff(x, 2))) / 1e-8 <= lim.max_accel


def test_raster_turn_arounds_stay_within_the_bandwidth():
    """Each turn-around is half a sine period at `bandwidth`: almost no power of x_d beyond 4x that, and
    the peak acceleration is that of the sine, v pi / tau."""
    for bw in (50.0, 100.0):
        t, xy_d = scans.raster(scans.RasterSpec(bandwidth=bw))
        x = xy_d[:, 0] - xy_d[:, 0].mean()
        power = np.abs(np.fft.rfft(x)) ** 2
        f = np.fft.rfftfreq(len(x), 1e-4)
        assert power[f > 4 * bw].sum() / power.sum() < 1e-6
        v = np.max(np.abs(np.diff(xy_d[:, 0]))) / 1e-4
        a = np.max(np.abs(np.diff(xy_d[:, 0], 2))) / 1e-8
        assert a == pytest.approx(v * np.pi * 2 * bw, rel=1e-3)


def test_raster_ramp_slow_axis():
    t, xy_d = scans.raster(scans.RasterSpec(slow_axis="ramp"))
    y = xy_d[:, 1]
    assert np.all(np.diff(y) >= 0) and y[0] == 0.0 and y[-1] == 60.0
    assert np.max(np.diff(y)) / 1e-4 == pytest.approx(60 / (20 * 0.1 - 0.01 + 0.02 / np.pi), rel=1e-3)


KINDS = {"raster": {}, "lissajous": {}, "spiral": {}, "nurbs": {"seed": 3}}


@pytest.mark.parametrize("kind", KINDS)
def test_scans_start_and_end_at_rest_within_the_limits_and_reproducibly(kind):
    lim = scans.ScanLimits()
    t, xy_d = scans.scan(kind, **KINDS[kind])
    assert xy_d.ndim == 2 and xy_d.shape == (len(t), 2) and np.allclose(np.diff(t), 1e-4)
    v = np.diff(xy_d, axis=0) / 1e-4
    assert np.all(np.abs(v) <= lim.max_speed)
    assert np.all(np.abs(np.diff(xy_d, 2, axis=0)) / 1e-8 <= lim.max_accel)
    for j, stroke in enumerate((lim.stroke_x, lim.stroke_y)):
        assert stroke[0] <= xy_d[:, j].min() and xy_d[:, j].max() <= stroke[1]
    assert np.all(np.abs(v[:10]) < 0.1) and np.all(np.abs(v[-10:]) < 0.1)      # um/s: at rest
    assert np.ptp(xy_d, axis=0).min() > 50                                     # and it does scan
    again = scans.scan(kind, **KINDS[kind])[1]
    assert np.array_equal(xy_d, again)


def test_nurbs_2d_is_seeded():
    a = scans.random_nurbs_2d(scans.Nurbs2DSpec(seed=1))[1]
    b = scans.random_nurbs_2d(scans.Nurbs2DSpec(seed=2))[1]
    assert not np.allclose(a, b)
    assert np.all(a[0] == [0.0, 0.0])
    assert abs(np.corrcoef(np.diff(a[:, 0]), np.diff(a[:, 1]))[0, 1]) < 0.9      # two curves, not one


ERRORS = [
    ("raster", {"line_rate": 40.0}, "line_rate = 40 Hz", "max_speed"),
    ("raster", {"x_range": (-20.0, 60.0)}, "x_range", "stroke_x"),
    ("raster", {"y_range": (0.0, 200.0)}, "y_range", "stroke_y"),
    ("raster", {"bandwidth": 5.0}, "bandwidth = 5 Hz", "line_rate"),
    ("raster", {"bandwidth": 1000.0}, "bandwidth = 1000 Hz", "max_accel"),
    ("raster", {"lines": 1}, "lines", ">= 2"),
    ("raster", {"slow_axis": "zigzag"}, "slow_axis", "step"),
    ("lissajous", {"freq_x": 100.0}, "freq_x = 100 Hz", "max_speed"),
    ("lissajous", {"freq_x": 20.0, "ramp": 0.0005}, "x as sampled", "max_accel"),
    ("spiral", {"rate": 100.0}, "rate = 100 Hz", "max_speed"),
    ("spiral", {"radius": 70.0}, "center/radius", "stroke_x"),
    ("nurbs", {"max_speed": 1e5}, "max_speed = 100000", "max_speed"),
    ("nurbs", {"duration": 0.1}, "duration", "rest"),
    ("raster", {"speed": 1.0}, "unknown parameter 'speed'", "line_rate"),
]


@pytest.mark.parametrize("kind,params,name,limit", ERRORS, ids=[f"{k}-{next(iter(p))}" for k, p, _, _ in ERRORS])
def test_scan_errors_name_the_parameter(kind, params, name, limit):
    with pytest.raises(ValueError) as err:
        scans.scan(kind, **params)
    assert name in str(err.value) and limit in str(err.value), str(err.value)


def test_scan_unknown_kind():
    with pytest.raises(ValueError, match="raster, lissajous, spiral, nurbs"):
        scans.scan("zigzag")
