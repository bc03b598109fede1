"""The Modelica package modelica/PiezoStage.mo, simulated with rumoca, against the real PiezoStage FMU.

Both get the same reference, sample by sample, with a noise-free sensor. The FMU is stepped one
sample at a time with fmpy (set x_r(t_k), doStep(t_k, Ts), read x(t_{k+1}) and u on [t_k, t_{k+1}));
the Modelica result is read at the sample instants (post-event values). See modelica/README.md.
"""
import warnings
from pathlib import Path

import numpy as np
import pytest

rm = pytest.importorskip("rumoca", reason="rumoca is not installed: the Modelica package cannot be simulated")
fmpy = pytest.importorskip("fmpy", reason="fmpy is not installed: the FMU cannot be run")
from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402

MO_DIR = Path(__file__).resolve().parents[1] / "modelica"
MSL_SUBSET = Path(__file__).resolve().parent / "msl_subset"   # the MSL classes ReflearnStage uses (rumoca has no MSL)
TS = 1e-4          # controller sample time (model.toml default)
T_END = 0.1        # 1000 samples
N = int(round(T_END / TS))
X_TOL = 1e-6       # um: allowed max |x_modelica - x_fmu| (achieved: below 1e-8 um)
U_TOL = 1e-6       # V: allowed max |u_modelica - u_fmu|
# ODE solver settings: tight enough that the continuous ODE matches the FMU's exact ZOH stepping
SIM_CONFIG = dict(solver="rk-like", rtol=1e-10, atol=1e-12)
# Modelica parameters that are FMU inputs under another name
FMU_NAME = {"u_ff_const": "u_ff", "d_const": "d"}


@pytest.fixture(scope="module")
def fmu_path():
    from reflearn.fmi.build import BuildError, build_all, bundled_fmu, fmu_path
    try:
        return bundled_fmu("PiezoStage", 2)
    except BuildError as err:   # e.g. the optional win64 cross-compile fails: linux64 is enough here
        warnings.warn(f"bundled_fmu failed, building linux64 only: {str(err).splitlines()[0]}")
        build_all(win64=False, log=lambda *_: None)
        return fmu_path("PiezoStage", 2)


@pytest.fixture(scope="module")
def session():
    return rm.Session(roots=[str(MO_DIR), str(MSL_SUBSET)])


def reference(t):
    """The documented test input of PiezoStage.Examples.StepAndSine: 10 um step at 1 ms + 5 um sin(2 pi 20 t)."""
    return np.where(t >= 1e-3, 10.0, 0.0) + 5.0 * np.sin(2 * np.pi * 20 * t)


def at_samples(res, names):
    """Post-event values at t_k = k*Ts, k = 0..N. rumoca reports each event twice (pre- and
    post-event, about 1 ulp apart) and adds points at state events (sensor quantisation):
    keep the last point on each sample instant."""
    t = res.time
    k = np.round(t / TS).astype(int)
    idx = np.flatnonzero(np.abs(t - k * TS) < 1e-6 * TS)
    idx = idx[np.r_[k[idx][1:] != k[idx][:-1], True]]
    assert np.array_equal(k[idx], np.arange(N + 1)), "a sample instant is missing from the rumoca result"
    return {n: np.asarray(res[n])[idx] for n in names}


def simulate_modelica(session, model, params=None, source=None):
    if source is None:
        m = session.load(str(MO_DIR / "PiezoStage.mo"), model=model)
    else:
        m = session.loads(source, model=model, filename=model + ".mo")
    if params:
        m = m.with_params(recompile=True, **params)
    res = m.simulate(t=(0.0, T_END), dt=TS, config=rm.SimConfig(**SIM_CONFIG))
    return at_samples(res, ["x", "x_true", "u", "r_s", "h"])


def run_fmu(path, x_r, params=None):
    """Step the FMU sample by sample; returns x(t_{k+1}) and u on [t_k, t_{k+1}) for k = 0..N-1."""
    md = read_model_description(str(path))
    var = {v.name: v for v in md.modelVariables}
    vr = {n: v.valueReference for n, v in var.items()}
    unzip = extract(str(path))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="stage")
    slave.instantiate()
    try:
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.setReal([vr["noise_rms"]], [0.0])
        for name, value in (params or {}).items():
            name = FMU_NAME.get(name, name)
            if name in var:   # the rest are Modelica-only (the test input's own parameters)
                setter = slave.setInteger if var[name].type == "Integer" else slave.setReal
                setter([vr[name]], [value])
        slave.setReal([vr["x_r"]], [x_r[0]])
        slave.exitInitializationMode()
        x, u = np.empty(N), np.empty(N)
        for k in range(N):
            slave.setReal([vr["x_r"]], [x_r[k]])
            slave.doStep(currentCommunicationPoint=k * TS, communicationStepSize=TS)
            x[k], u[k] = slave.getReal([vr["x"], vr["u"]])
        slave.terminate()
    finally:
        slave.freeInstance()
    return x, u


def compare(mo, fmu):
    x_fmu, u_fmu = fmu
    dx = np.max(np.abs(mo["x"][1:] - x_fmu))
    du = np.max(np.abs(mo["u"][:N] - u_fmu))
    assert dx < X_TOL, f"max |x_modelica - x_fmu| = {dx:.3g} um"
    assert du < U_TOL, f"max |u_modelica - u_fmu| = {du:.3g} V"
    return dx, du


# Cases of PiezoStage.Examples.StepAndSine: defaults (PID), the delay line, amplifier saturation with
# anti-windup, negative voltages (Bouc-Wen zero crossings), a feedforward-only run, and stable settings
# of the PD and LADRC laws (their model.toml defaults drive this plant into a saturated limit cycle).
CASES = {
    "pid": {},
    "no-delay": {"delay_samples": 0},
    "delay-3": {"delay_samples": 3},
    "saturation": {"step_height": 200.0},
    "negative": {"step_height": -40.0, "sine_amp": 20.0},
    "pid-kd-gain-offset": {"Kd": 2e-6, "sensor_gain": 1.1, "d_const": 2.0},
    "feedforward-only": {"controller": 3, "u_ff_const": 20.0},
    "pd": {"controller": 1, "pd_K": 5e-6, "pd_alpha": 2000.0},
    "ladrc": {"controller": 2, "ladrc_b0": 30000.0},
}


@pytest.mark.parametrize("params", CASES.values(), ids=CASES.keys())
def test_step_and_sine_matches_fmu(session, fmu_path, params):
    mo = simulate_modelica(session, "PiezoStage.Examples.StepAndSine", params)
    # the controller saw the documented input (the FMU is fed exactly the values it saw)
    t_k = np.arange(N + 1) * TS
    expected = reference(t_k) if not params else None
    if expected is not None:
        assert np.max(np.abs(mo["r_s"] - expected)) < 1e-9
    compare(mo, run_fmu(fmu_path, mo["r_s"], params))


def test_table_reference_matches_fmu(session, fmu_path):
    """x_r from a parameter-array time table (one point per sample) instead of a time expression."""
    t_k = np.arange(N + 1) * TS
    y_k = reference(t_k)
    arr = lambda a: "{" + ", ".join(f"{v:.17g}" for v in a) + "}"
    src = (f"model TableRun\n  extends PiezoStage.Examples.TableReference(n = {N + 1}, tt = {arr(t_k)}, "
           f"yy = {arr(y_k)});\nend TableRun;\n")
    mo = simulate_modelica(session, "TableRun", source=src)
    assert np.max(np.abs(mo["r_s"] - y_k)) < 1e-9
    compare(mo, run_fmu(fmu_path, y_k))


def test_step_reaches_target(session):
    """Physics: the PID loop (integral action) brings the stage to the 10 um step, the hysteresis
    voltage stays on the Bouc-Wen bound Ad/(beta + gamma), and the applied voltage is k*x + h."""
    mo = simulate_modelica(session, "PiezoStage.Examples.Step")
    x = mo["x_true"]
    assert np.all(np.abs(x[:11]) < 1e-12)              # nothing moves before the step is applied
    assert abs(x[-1] - 10.0) < 0.01                     # within 10 nm of the target after 0.1 s
    assert np.max(x) < 12.0                             # a moderate overshoot only
    assert np.max(np.abs(mo["h"])) < 0.33 / (0.025 + 0.008)
    assert mo["u"][-1] == pytest.approx(x[-1] + mo["h"][-1], abs=0.3)  # static balance (creep share aside)


# ---- modelica/ReflearnStage: the library to wire in a diagram ----

LIBRARY = MO_DIR / "ReflearnStage" / "package.mo"


def library_classes(text: str, prefix: str = "ReflearnStage") -> list[str]:
    """Full names of the blocks and models of a one-file package (nesting by package ... end NAME;)."""
    import re
    stack, out = [], []
    for line in text.splitlines():
        m = re.match(r"\s*(?:partial\s+)?(package|block|model|function|connector)\s+(\w+)\b(?!\s*=)", line)
        if m:
            stack.append(m.group(2))
            if m.group(1) in ("block", "model") and not line.lstrip().startswith("partial"):
                out.append(".".join(stack))
        elif stack and re.match(rf"\s*end\s+{stack[-1]}\s*;", line):
            stack.pop()
    return [n for n in out if n.startswith(prefix)]


def unresolved(session, path: Path) -> dict:
    """Every block and model compiled on its own: rumoca's validate() checks syntax only, and an
    undefined name in a class that no example uses would pass it."""
    bad = {}
    for name in library_classes(path.read_text()):
        try:
            session.load(str(path), model=name)
        except Exception as e:     # rumoca.CompileError: unresolved type / component references
            bad[name] = str(e).splitlines()[0]
    return bad


def test_library_resolves_every_name_and_the_check_catches_a_typo(session, tmp_path):
    names = library_classes(LIBRARY.read_text())
    assert {"ReflearnStage.Servo", "ReflearnStage.Stage", "ReflearnStage.Examples.StepAndSine", "ReflearnStage.CoupledStage",
            "ReflearnStage.Coupling", "ReflearnStage.XYStage", "ReflearnStage.Examples.XYStepAndSine"} <= set(names)
    assert unresolved(session, LIBRARY) == {}
    typo = tmp_path / "ReflearnStage" / "package.mo"
    typo.parent.mkdir()
    typo.write_text(LIBRARY.read_text().replace(
        "  package Examples", "  block Unused\n    Modelica.Blocks.Interfaces.RealOutptu y;\n  equation\n"
        "    y = undefinedName;\n  end Unused;\n\n  package Examples", 1))
    assert rm.validate(str(typo)) == []          # syntax: fine
    bad = unresolved(rm.Session(roots=[str(tmp_path), str(MSL_SUBSET)]), typo)
    assert list(bad) == ["ReflearnStage.Unused"] and "RealOutptu" in bad["ReflearnStage.Unused"]


def test_library_has_units_connectors_documentation_and_an_experiment():
    import re
    text = LIBRARY.read_text()
    blocks = re.findall(r"\n  (?:partial )?block (\w+)(.*?)\n  end \1;", text, re.S)
    assert {b for b, _ in blocks} == {"Servo", "PartialStage", "Stage", "CoupledStage", "Coupling", "XYStage"}
    for name, body in blocks:
        assert "annotation(Documentation(info" in body, name
        for decl in re.findall(r"^\s*(?:parameter Real|Modelica\.Blocks\.Interfaces\.Real\w+) \w+[^;]*;", body, re.M):
            assert "unit = " in decl, (name, decl)
    assert "uses(Modelica(version = \"4.0.0\"))" in text
    assert re.search(r"experiment\(StartTime = 0, StopTime = 0\.1, Interval = 1e-4", text)


def test_library_example_matches_fmu(session, fmu_path):
    """Examples.StepAndSine (Servo and Stage wired with connect()) against the FMU with the same input."""
    m = session.load(str(LIBRARY), model="ReflearnStage.Examples.StepAndSine")
    res = m.simulate(t=(0.0, T_END), dt=TS, config=rm.SimConfig(**SIM_CONFIG))
    mo = at_samples(res, ["stage.x", "servo.u", "servo.r_s"])
    assert np.max(np.abs(mo["servo.r_s"] - reference(np.arange(N + 1) * TS))) < 1e-9
    compare({"x": mo["stage.x"], "u": mo["servo.u"]}, run_fmu(fmu_path, mo["servo.r_s"]))


# ---- ReflearnStage.XYStage: the twin of fmus/XYStage ----

@pytest.fixture(scope="module")
def xy_fmu_path(fmu_path):
    from reflearn.fmi.build import fmu_path as path_of
    return path_of("XYStage", 2)     # built beside PiezoStage by the fmu_path fixture


# Modelica modifiers of Examples.XYStepAndSine's XYStage -> the FMU's parameters
XY_CASES = {
    "defaults": ("", {}),
    "decoupled": ("k_xy = 0, k_yx = 0, m_xy = 0, m_yx = 0", {"k_xy": 0.0, "k_yx": 0.0, "m_xy": 0.0, "m_yx": 0.0}),
    "strong-coupling-and-axis-parameters": (
        "k_yx = 0.1, m_xy = -0.05, m_yx = 0.2, servoY(Kp = 0.02), stageY(k = 1.2), servoX(delay_samples = 2)",
        {"k_yx": 0.1, "m_xy": -0.05, "m_yx": 0.2, "Kp_y": 0.02, "k_y": 1.2, "delay_samples_x": 2}),
}


@pytest.mark.parametrize("case", XY_CASES.values(), ids=XY_CASES.keys())
def test_library_xy_example_matches_fmu(session, xy_fmu_path, case):
    """Examples.XYStepAndSine (two Servos, two CoupledStages and the Coupling) against the XYStage FMU with
    the same inputs, noise off: both axes' x and u to 1e-6, and the coupling moves them by far more."""
    from conftest import step_fmu
    modifier, params = case
    src = f"model XYRun\n  extends ReflearnStage.Examples.XYStepAndSine(stage({modifier}));\nend XYRun;\n"
    m = session.load(str(LIBRARY), model="ReflearnStage.Examples.XYStepAndSine")   # loads() resolves only loaded classes
    if modifier:
        m = session.loads(src, model="XYRun", filename="XYRun.mo")
    res = m.simulate(t=(0.0, T_END), dt=TS, config=rm.SimConfig(**SIM_CONFIG))
    names = ["stage.x", "stage.y", "stage.servoX.u", "stage.servoY.u", "stage.servoX.r_s", "stage.servoY.r_s"]
    mo = at_samples(res, names)
    inputs = {"x_r": mo["stage.servoX.r_s"][:N], "y_r": mo["stage.servoY.r_s"][:N]}
    quiet = {"noise_rms_x": 0.0, "noise_rms_y": 0.0}
    fmu = step_fmu(xy_fmu_path, inputs, ["x", "y", "u_x", "u_y"], {**quiet, **params})
    for axis in ("x", "y"):
        compare({"x": mo[f"stage.{axis}"], "u": mo[f"stage.servo{axis.upper()}.u"]}, (fmu[axis], fmu[f"u_{axis}"]))
    if params != XY_CASES["decoupled"][1]:
        off = step_fmu(xy_fmu_path, inputs, ["x", "y"], {**quiet, **params, **XY_CASES["decoupled"][1]})
        assert max(np.max(np.abs(off[a] - fmu[a])) for a in "xy") > 1000 * X_TOL
