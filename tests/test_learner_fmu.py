"""The C learner FMU (fmus/ReferenceLearner), driven for real through fmpy and held against
the Python learners (reflearn.learn.rbfnn, reflearn.learn.ilc) sample by sample."""
import re
import shutil
import zipfile

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.validation import validate_fmu

from reflearn.fmi import build as fmubuild
from reflearn.roles import Command, IterationRecord, LearningStopped
from reflearn.fmi.component import FmuComponent, set_values
from reflearn.learn.fmu_learner import FmuLearner, fmi2_callbacks, write_table
from reflearn.learn.ilc import IlcLearner
from reflearn.metrics import tracking_metrics
from reflearn.learn.rbfnn import RbfnnLearner
from reflearn.trajectories import NurbsSpec, random_nurbs

from conftest import WIN64, fmi_names, win64_dll_dump

TS = 1e-4
TOL = 1e-9   # um per sample


@pytest.fixture(scope="module")
def learner():
    fmubuild.build_all(log=lambda *_: None)
    return {v: fmubuild.fmu_path("ReferenceLearner", v) for v in (2, 3)}


@pytest.fixture(scope="module")
def plant():
    fmubuild.build_all(log=lambda *_: None)
    p = FmuComponent(fmubuild.fmu_path("PiezoStage", 2))
    yield p
    p.close()


@pytest.fixture(scope="module")
def task():
    return random_nurbs(NurbsSpec(seed=3, duration=0.3))


class Host:
    """A sample-by-sample host for the learner FMU, like a Simulink FMU Import block: at
    t_k read the outputs, set the inputs, doStep(t_k, h). Resources (tables) are written
    into a private copy of the FMU; the FMU's log is kept in self.log."""

    def __init__(self, fmu, tmp_path, tables=None, version=None, name="h"):
        self.md = read_model_description(str(fmu))
        self.version = int(self.md.fmiVersion[0])
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.dir = tmp_path / f"unzip_{name}"
        if self.dir.exists():
            shutil.rmtree(self.dir)
        extract(str(fmu), str(self.dir))
        (self.dir / "resources").mkdir(exist_ok=True)
        for fname, (t, v) in (tables or {}).items():
            write_table(self.dir / "resources" / fname, t, v, fname.split(".")[0])
        self.log = []
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave
        cls = FMU2Slave if self.version == 2 else FMU3Slave
        self.s = cls(guid=self.md.guid, unzipDirectory=str(self.dir),
                     modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        if self.version == 2:
            self.cb = fmi2_callbacks(self.log.append)
            self.s.instantiate(callbacks=self.cb)
        else:
            self.s.instantiate(logMessage=lambda *a: self.log.append(a[-1].decode()))
        self.t = 0.0
        self.k = 0

    def init(self, **params):
        if self.version == 2:
            self.s.setupExperiment(startTime=0.0)
        set_values(self.s, self.vars, params, self.version)
        if self.version == 2:
            self.s.enterInitializationMode()
        else:
            self.s.enterInitializationMode(startTime=0.0)
        self.s.exitInitializationMode()
        return self

    def real(self, name):
        f = self.s.getReal if self.version == 2 else self.s.getFloat64
        return f([self.vars[name].valueReference])[0]

    def int(self, name):
        f = self.s.getInteger if self.version == 2 else self.s.getInt32
        return int(f([self.vars[name].valueReference])[0])

    def set(self, **values):
        f = self.s.setReal if self.version == 2 else self.s.setFloat64
        for n, v in values.items():
            f([self.vars[n].valueReference], [float(v)])

    def step(self, n=1):
        self.s.doStep(self.t, n * TS) if self.version == 3 else self.s.doStep(self.t, n * TS)
        self.k += n
        self.t = self.k * TS

    def repetition(self, x, gap=0, x_d=None, outputs=("x_r",)):
        """Feed one repetition's x (and x_d), then the gap; returns the outputs read at each
        t_k of the repetition (what the host applies during [t_k, t_k+1))."""
        got = {o: np.empty(len(x)) for o in outputs}
        for k in range(len(x)):
            if x_d is not None:
                self.set(x_d=x_d[k])
            for o in outputs:
                got[o][k] = self.real(o)
            self.set(x=x[k])
            self.step()
        for _ in range(gap):
            self.set(x=-12345.0)     # ignored during the gap
            self.step()
        return got

    def close(self):
        try:
            self.s.freeInstance()
        except Exception:
            pass


def _record(j, t, x_d, x_r, x):
    return IterationRecord(j, t, x_d, x_r, None, x, tracking_metrics(x, x_d))


# ---------------------------------------------------------------- (a) conformance

@pytest.mark.parametrize("version", [2, 3])
def test_fmpy_validate(learner, version):
    assert validate_fmu(str(learner[version])) == []
    md = read_model_description(str(learner[version]))
    names = {v.name for v in md.modelVariables}
    assert {"x", "x_d", "x_r", "u_ff", "repetition", "e_rms_last", "stopped", "best_repetition",
            "Ts", "period", "gap", "method", "scale", "learning", "start_repetition", "patience", "state_file"} <= names


def test_no_direct_feedthrough_from_x(learner):
    with zipfile.ZipFile(learner[2]) as z:
        xml2 = z.read("modelDescription.xml").decode()
    with zipfile.ZipFile(learner[3]) as z:
        xml3 = z.read("modelDescription.xml").decode()
    md = read_model_description(str(learner[2]))
    index = {v.name: i for i, v in enumerate(md.modelVariables, start=1)}
    outputs = re.search(r"<Outputs>(.*)</Outputs>", xml2).group(1)
    deps = dict(re.findall(r'index="(\d+)" dependencies="([^"]*)"', outputs))
    assert deps[str(index["x_r"])].split() == [str(index["x_d"])]
    assert all(str(index["x"]) not in d.split() for d in deps.values())
    assert len(deps) == 6
    md3 = read_model_description(str(learner[3]))
    vr3 = {v.name: v.valueReference for v in md3.modelVariables}
    for m in re.finditer(r'<Output valueReference="(\d+)" dependencies="([^"]*)"', xml3):
        assert str(vr3["x"]) not in m.group(2).split()
    # the initial values too (no dependencies attribute is "every input": OMSimulator saw an algebraic loop)
    initial = dict(re.findall(r'index="(\d+)" dependencies="([^"]*)"', re.search(r"<InitialUnknowns>(.*)"
                                                                                "</InitialUnknowns>", xml2).group(1)))
    assert len(initial) == 6 and all(str(index["x"]) not in d.split() for d in initial.values())
    assert str(index["x_d"]) in initial[str(index["x_r"])].split() and str(index["Ts"]) in initial[str(index["x_r"])].split()
    inits3 = re.findall(r'<InitialUnknown valueReference="(\d+)" dependencies="([^"]*)"', xml3)
    assert len(inits3) == 6 and all(str(vr3["x"]) not in d.split() for _, d in inits3)


@pytest.mark.parametrize("version,folder", WIN64)
def test_win64_dll(learner, tmp_path, version, folder):
    dump = win64_dll_dump(learner[version], folder, "ReferenceLearner", tmp_path)
    for name in fmi_names(version, ("Instantiate", "DoStep", "FreeInstance", "Reset", "Terminate",
                                    "GetFMUstate" if version == 2 else "GetFMUState")):
        assert re.search(rf"\b{name}\b", dump), name


# ---------------------------------------------------------------- (b) C against Python

def _compare(learner_fmu, plant, task, python, method, tmp_path, gap, reps=10, **params):
    """Reps of the master's loop: the plant (reset each time) runs the Python learner's x_r,
    the same record goes to the Python learner and, sample by sample, to the FMU; the FMU's
    x_r read during each repetition is compared with the Python command for it."""
    t, x_d = task
    host = Host(learner_fmu, tmp_path, {"x_d.csv": (t, x_d)}, name=f"cmp{method}{gap}")
    host.init(Ts=TS, gap=gap, method=method, **params)
    cmd = python.start(t, x_d, Command(x_d.copy()))
    worst, stopped_py = 0.0, None
    outs = ("x_r", "u_ff")
    for j in range(1, reps + 1):
        x = plant.simulate({"x_r": cmd.x_r, **({"u_ff": cmd.u_ff} if cmd.u_ff is not None else {})})["x"]
        got = host.repetition(x, gap=gap, outputs=outs)
        worst = max(worst, float(np.max(np.abs(got["x_r"] - cmd.x_r))))
        if cmd.u_ff is not None:
            worst = max(worst, float(np.max(np.abs(got["u_ff"] - cmd.u_ff))))
        rec = _record(j, t, x_d, cmd.x_r, x)
        assert host.int("repetition") == j
        assert host.real("e_rms_last") == pytest.approx(rec.metrics["e_rms"], rel=1e-12)
        if stopped_py is None:
            try:
                cmd = python.update(rec)
            except LearningStopped:
                stopped_py = j
        if stopped_py is not None:
            break
    host.close()
    return worst, stopped_py, host


@pytest.mark.parametrize("gap", [0, 7])
def test_rbfnn_c_matches_python(learner, plant, task, tmp_path, gap):
    worst, stopped, host = _compare(learner[2], plant, task, RbfnnLearner(TS), 0, tmp_path, gap)
    print(f"RBFNN gap {gap}: max |x_r C - x_r Python| = {worst:.3g} um")
    assert stopped is None
    assert worst <= TOL


def test_rbfnn_c_matches_python_fmi3_with_other_gains(learner, plant, task, tmp_path):
    """The paper's parametrisation of the gain (Q given: L = alpha^2 K Q |S|^2 with 5 nodes, L = 0.59 here),
    another cut-off on e and another robustness filter on the correction."""
    opts = dict(alpha=600.0, K=0.05, Q=1.1e-5, nodes=5, spacing=0.04, width=0.07, cutoff=250.0, q_cutoff=700.0)
    py = RbfnnLearner(TS, **opts)
    assert 0.55 < py.learning_gain < 0.65
    worst, stopped, _ = _compare(learner[3], plant, task, py, 0, tmp_path, 3, reps=6, **opts)
    assert stopped is None and worst <= TOL


@pytest.mark.parametrize("gap", [0, 5])
def test_rbfnn_without_the_robustness_filter_matches_python(learner, plant, task, tmp_path, gap):
    """q_cutoff = 0: the paper's law, Eq. (22) alone."""
    worst, stopped, _ = _compare(learner[2], plant, task, RbfnnLearner(TS, q_cutoff=0.0), 0, tmp_path, gap, reps=5,
                                 q_cutoff=0.0)
    assert stopped is None and worst <= TOL


@pytest.mark.parametrize("gap", [0, 4])
def test_ilc_x_r_c_matches_python(learner, plant, task, tmp_path, gap):
    worst, stopped, _ = _compare(learner[2], plant, task, IlcLearner(TS, target="x_r"), 1, tmp_path, gap, reps=8)
    print(f"ILC x_r gap {gap}: max diff {worst:.3g} um")
    assert worst <= TOL


def test_ilc_with_q_filter_and_u_ff_match_python(learner, plant, task, tmp_path):
    worst, _, _ = _compare(learner[2], plant, task, IlcLearner(TS, target="x_r", q_cutoff=500.0, lead=3), 1,
                           tmp_path, 2, reps=5, ilc_q_cutoff=500.0, ilc_lead=3)
    assert worst <= TOL
    worst, _, _ = _compare(learner[2], plant, task, IlcLearner(TS, target="u_ff", gain=0.3), 2, tmp_path, 2,
                           reps=4, ilc_gain=0.3)
    assert worst <= TOL


def test_fmu_learner_adapter_matches_python_for_ten_iterations(learner, plant, task):
    t, x_d = task
    for version in (2, 3):
        fl, py = FmuLearner(learner[version], TS), RbfnnLearner(TS)
        cf, cp = fl.start(t, x_d, Command(x_d.copy())), py.start(t, x_d, Command(x_d.copy()))
        worst = 0.0
        for j in range(1, 11):
            worst = max(worst, float(np.max(np.abs(cf.x_r - cp.x_r))))
            x = plant.simulate({"x_r": cf.x_r})["x"]
            rec = _record(j, t, x_d, cf.x_r, x)
            cf, cp = fl.update(rec), py.update(rec)
        worst = max(worst, float(np.max(np.abs(cf.x_r - cp.x_r))))
        assert fl.repetition == 10
        # the state round trip through the adapter
        st = fl.state()
        x = plant.simulate({"x_r": cf.x_r})["x"]
        a = fl.update(_record(11, t, x_d, cf.x_r, x)).x_r
        fl.set_state(st)
        b = fl.update(_record(11, t, x_d, cf.x_r, x)).x_r
        assert np.array_equal(a, b)
        fl.close()
        print(f"FmuLearner FMI {version}: max |diff| over 10 iterations {worst:.3g} um")
        assert worst <= TOL


def test_guard_stops_like_python_and_keeps_the_best(learner, plant, task, tmp_path):
    """A learning gain too large for the loop: both stop at the same repetition, and the FMU
    then plays the reference of its best repetition."""
    t, x_d = task
    py = IlcLearner(TS, target="x_r", gain=1.9, lead=0)
    host = Host(learner[2], tmp_path, {"x_d.csv": (t, x_d)}, name="guard")
    host.init(Ts=TS, method=1, ilc_gain=1.9, ilc_lead=0, gap=2)
    cmd = py.start(t, x_d, Command(x_d.copy()))
    played, e = {}, {}
    stop_py = None
    for j in range(1, 16):
        x = plant.simulate({"x_r": cmd.x_r})["x"]
        got = host.repetition(x, gap=2)["x_r"]
        assert np.max(np.abs(got - cmd.x_r)) <= TOL
        played[j], e[j] = got, host.real("e_rms_last")
        try:
            cmd = py.update(_record(j, t, x_d, cmd.x_r, x))
        except LearningStopped:
            stop_py = j
            break
    assert stop_py is not None, "the gain should make ILC diverge"
    assert host.int("stopped") == 1 and host.int("repetition") == stop_py
    best = host.int("best_repetition")
    assert best == min(e, key=e.get)
    nxt = host.repetition(np.zeros(len(x_d)), gap=2)["x_r"]
    assert np.array_equal(nxt, played[best])
    assert any("learning stopped" in m for m in host.log)
    host.close()


# ---------------------------------------------------------------- input mode and scale

def test_x_d_as_input(learner, plant, task, tmp_path):
    """No x_d table: the first repetition records x_d and plays it (feedthrough from x_d),
    the fit and the first update run in the gap; from the second repetition on x_r is the
    Python learner's."""
    t, x_d = task
    n = len(x_d)
    host = Host(learner[2], tmp_path, name="input").init(Ts=TS, period=n, gap=5)
    py = RbfnnLearner(TS)
    cmd = py.start(t, x_d, Command(x_d.copy()))
    x = plant.simulate({"x_r": x_d})["x"]
    got = host.repetition(x, gap=5, x_d=x_d)["x_r"]
    assert np.array_equal(got, x_d)
    assert np.max(np.abs(cmd.x_r - x_d)) <= 1e-9 * max(1, np.max(np.abs(x_d)))   # Python's fit tolerance
    cmd = py.update(_record(1, t, x_d, x_d, x))
    for j in range(2, 5):
        x = plant.simulate({"x_r": cmd.x_r})["x"]
        got = host.repetition(x, gap=5, x_d=x_d)["x_r"]
        assert np.max(np.abs(got - cmd.x_r)) <= TOL
        cmd = py.update(_record(j, t, x_d, cmd.x_r, x))
    # a different x_d in a later repetition is an error
    bad = x_d.copy()
    bad[10] += 1.0
    with pytest.raises(Exception):
        host.repetition(x, gap=5, x_d=bad)
    assert any("must repeat" in m for m in host.log)
    host.close()


def test_scale_metres(learner, plant, task, tmp_path):
    t, x_d = task
    um = Host(learner[2], tmp_path, {"x_d.csv": (t, x_d)}, name="um").init(Ts=TS, gap=1)
    m = Host(learner[2], tmp_path, {"x_d.csv": (t, x_d * 1e-6)}, name="m").init(Ts=TS, gap=1, scale=1e6)
    py = RbfnnLearner(TS)
    cmd = py.start(t, x_d, Command(x_d.copy()))
    for j in range(1, 5):
        x = plant.simulate({"x_r": cmd.x_r})["x"]
        a = um.repetition(x, gap=1)["x_r"]
        b = m.repetition(x * 1e-6, gap=1)["x_r"]
        assert np.max(np.abs(b * 1e6 - a)) <= TOL
        assert m.real("e_rms_last") * 1e6 == pytest.approx(um.real("e_rms_last"), rel=1e-9)
        cmd = py.update(_record(j, t, x_d, cmd.x_r, x))
    um.close()
    m.close()


# ---------------------------------------------------------------- (c) state

def _loop(host, plant, x_d, reps, gap):
    """Learner and plant in one loop (the plant reset each repetition, as in our master)."""
    xs = []
    for _ in range(reps):
        # the reference of this repetition, read while the x of the same repetition comes in:
        # no feedthrough from x, so the plant can run it afterwards with the same numbers
        state = host.s.getFMUState()
        k0 = host.k
        x_r = host.repetition(np.zeros(len(x_d)), gap=0)["x_r"]
        host.s.setFMUState(state)
        host.s.freeFMUState(state)
        host.k, host.t = k0, k0 * TS
        x = plant.simulate({"x_r": x_r})["x"]
        got = host.repetition(x, gap=gap)["x_r"]
        assert np.array_equal(got, x_r)
        xs.append(got)
    return xs


@pytest.mark.parametrize("method", [0, 1])
def test_save_restart_load_equals_one_run(learner, plant, task, tmp_path, method):
    t, x_d = task
    tables = {"x_d.csv": (t, x_d)}
    params = dict(Ts=TS, gap=3, method=method)
    one = Host(learner[2], tmp_path, tables, name="one").init(**params)
    ten = _loop(one, plant, x_d, 10, 3)
    one.close()
    sf = tmp_path / f"learned{method}.bin"
    first = Host(learner[2], tmp_path, tables, name="first").init(state_file=str(sf), **params)
    a = _loop(first, plant, x_d, 5, 3)
    first.s.terminate()
    first.close()
    assert sf.exists()
    second = Host(learner[3], tmp_path, tables, name="second").init(state_file=str(sf), **params)  # FMI 3 reads it too
    assert second.int("repetition") == 5
    b = _loop(second, plant, x_d, 5, 3)
    second.close()
    for j, (p, q) in enumerate(zip(a + b, ten), start=1):
        assert np.array_equal(p, q), f"repetition {j}"


@pytest.mark.parametrize("version", [2, 3])
def test_fmu_state_round_trip_mid_repetition_and_mid_gap(learner, plant, task, tmp_path, version):
    t, x_d = task
    n = len(x_d)
    host = Host(learner[version], tmp_path, {"x_d.csv": (t, x_d)}, name=f"rt{version}").init(Ts=TS, gap=20)
    x = plant.simulate({"x_r": x_d})["x"]
    host.repetition(x, gap=0)
    host.step(5)      # into the gap: the update is running
    for where in ("gap", "repetition"):
        st = host.s.getFMUState()
        blob = host.s.serializeFMUState(st)
        k0 = host.k

        def run():
            host.k, host.t = k0, k0 * TS
            out = []
            for i in range(n + 40):
                out.append(host.real("x_r"))
                host.set(x=x[i % n])
                host.step()
            return np.array(out)
        a = run()
        host.s.setFMUState(st)
        b = run()
        des = host.s.deSerializeFMUstate if version == 2 else host.s.deserializeFMUState
        st2 = des(blob)
        host.s.setFMUState(st2)
        c = run()
        assert np.array_equal(a, b) and np.array_equal(a, c), where
        host.s.freeFMUState(st)
        host.s.freeFMUState(st2)
        host.step(7)  # now mid-repetition
    host.close()


# ---------------------------------------------------------------- (d) bad parameters

def _expect_error(host, call, text):
    with pytest.raises(Exception):
        call()
    assert any(text in m for m in host.log), (text, host.log)


def test_bad_parameters_give_errors_with_a_message(learner, task, tmp_path):
    t, x_d = task
    fmu = learner[2]
    tab = {"x_d.csv": (t, x_d)}
    h = Host(fmu, tmp_path, name="p0")
    _expect_error(h, lambda: h.init(Ts=TS), "period = 0 and no resources/x_d.csv")
    h.close()
    for name, value, text in (("alpha", -1.0, "alpha = -1 is outside"), ("K", float("nan"), "K = nan"),
                              ("ilc_gain", -0.5, "ilc_gain = -0.5 is outside"), ("scale", -1.0, "scale = -1")):
        h = Host(fmu, tmp_path, tab, name="neg")
        _expect_error(h, lambda: h.init(Ts=TS, **{name: value}), text)
        h.close()
    for params, text in (({"alpha": 0.0}, "must be positive"), ({"cutoff": 6000.0}, "Nyquist"),
                         ({"q_cutoff": 5000.0}, "q_cutoff = 5000 Hz"), ({"drift": 0.5}, "drift = 0.5"),
                         ({"nodes": 9}, "these change nothing"), ({"width": 0.02, "spacing": 0.5}, "set Q"),
                         ({"period": 17}, "period = 17, but resources/x_d.csv has"),
                         ({"method": 1, "ilc_lead": 5000}, "ilc_lead = 5000")):
        h = Host(fmu, tmp_path, tab, name="bad")
        _expect_error(h, lambda: h.init(Ts=TS, **params), text)
        h.close()
    h = Host(fmu, tmp_path, {**tab, "x_init.csv": (t[:-1], x_d[:-1])}, name="len")
    _expect_error(h, lambda: h.init(Ts=TS), f"x_init.csv has {len(x_d) - 1} rows, the period is {len(x_d)}")
    h.close()
    h = Host(fmu, tmp_path, {"x_d.csv": (t * 2, x_d)}, name="ts")
    _expect_error(h, lambda: h.init(Ts=TS), "the time column must advance by Ts")
    h.close()
    h = Host(fmu, tmp_path, tab, name="step").init(Ts=TS)
    _expect_error(h, lambda: h.s.doStep(0.0, 0.0), "communication step 0 s: it must be > 0")
    h.close()


def test_state_file_from_another_trajectory_or_method(learner, plant, task, tmp_path):
    t, x_d = task
    sf = tmp_path / "s.bin"
    h = Host(learner[2], tmp_path, {"x_d.csv": (t, x_d)}, name="w").init(Ts=TS, state_file=str(sf))
    h.repetition(plant.simulate({"x_r": x_d})["x"])
    h.s.terminate()
    h.close()
    other = x_d.copy()
    other[100] += 0.5
    h = Host(learner[2], tmp_path, {"x_d.csv": (t, other)}, name="o")
    _expect_error(h, lambda: h.init(Ts=TS, state_file=str(sf)), "learned for another trajectory")
    h.close()
    h = Host(learner[2], tmp_path, {"x_d.csv": (t, x_d)}, name="m")
    _expect_error(h, lambda: h.init(Ts=TS, method=1, state_file=str(sf)), "written with method 0")
    h.close()
    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"not a state" * 10)
    h = Host(learner[2], tmp_path, {"x_d.csv": (t, x_d)}, name="j")
    _expect_error(h, lambda: h.init(Ts=TS, state_file=str(junk)), "not a ReferenceLearner state file")
    h.close()


def test_start_repetition_and_learning_switch(learner, plant, task, tmp_path):
    """start_repetition = 3: repetitions 1-3 play the fitted x_init, and the first update uses
    repetition 3's error (the Python learner given only that record); learning = 0 (tunable)
    keeps the reference from the next repetition on."""
    t, x_d = task
    host = Host(learner[2], tmp_path, {"x_d.csv": (t, x_d)}, name="sr").init(Ts=TS, gap=2, start_repetition=3)
    py = RbfnnLearner(TS)
    first = py.start(t, x_d, Command(x_d.copy())).x_r
    x = {}
    for j in (1, 2, 3):
        x[j] = plant.simulate({"x_r": first}, overrides={"noise_seed": 100 + j})["x"]
        got = host.repetition(x[j], gap=2)["x_r"]
        assert np.max(np.abs(got - first)) <= TOL
        if j == 1:
            ref1 = got
        else:
            assert np.array_equal(got, ref1)
    cmd = py.update(_record(3, t, x_d, first, x[3]))
    x4 = plant.simulate({"x_r": cmd.x_r})["x"]
    got = host.repetition(x4, gap=2)["x_r"]
    assert np.max(np.abs(got - cmd.x_r)) <= TOL and np.max(np.abs(got - first)) > 1e-3
    host.s.setInteger([host.vars["learning"].valueReference], [0])
    ref5 = host.repetition(x4, gap=2)["x_r"]        # updated from repetition 4 (learning was on when it began)
    assert np.max(np.abs(ref5 - got)) > 1e-4
    ref6 = host.repetition(x4, gap=2)["x_r"]
    ref7 = host.repetition(x4 + 0.5, gap=2)["x_r"]
    assert np.array_equal(ref6, ref5) and np.array_equal(ref7, ref5)
    host.close()


def test_terminate_during_the_gap_finishes_the_update(learner, plant, task, tmp_path):
    t, x_d = task
    tables = {"x_d.csv": (t, x_d)}
    one = Host(learner[2], tmp_path, tables, name="g1").init(Ts=TS, gap=50)
    xs = [plant.simulate({"x_r": x_d}, overrides={"noise_seed": s})["x"] for s in (1, 2, 3)]
    for x in xs[:2]:
        one.repetition(x, gap=50)
    ref3 = one.repetition(xs[2], gap=50)["x_r"]
    one.close()
    sf = tmp_path / "gap.bin"
    a = Host(learner[2], tmp_path, tables, name="g2").init(Ts=TS, gap=50, state_file=str(sf))
    a.repetition(xs[0], gap=50)
    a.repetition(xs[1], gap=3)     # 3 of the 50 gap steps: the update is still running
    a.s.terminate()
    a.close()
    b = Host(learner[2], tmp_path, tables, name="g3").init(Ts=TS, gap=50, state_file=str(sf))
    assert np.array_equal(b.repetition(xs[2], gap=50)["x_r"], ref3)
    b.close()


def _run_master(in_tmp, methods: str, iters: int, extra=(), name="s.toml"):
    import json
    from conftest import SMALL_DNN
    from reflearn import scenario as scen
    from reflearn.master import run_scenario
    path = in_tmp / name
    path.write_text(SMALL_DNN.format(iters=iters) + methods)
    root = run_scenario(scen.load(path, list(extra)), file=path, quiet=True)
    return json.loads((root / "metrics.json").read_text()), root


def test_master_runs_the_c_learner_like_the_python_one(fmus, in_tmp):
    """learner = "fmu" in a scenario: the C learner FMU in our master gives the Python
    learner's iterations (same plant runs, same noise seeds)."""
    from reflearn.results import RunFolder
    m, root = _run_master(in_tmp, "[[method]]\nname='py'\nlearner='rbfnn'\n"
                                  "[[method]]\nname='c'\nlearner='fmu'\n"
                                  "[[method]]\nname='ilc_c'\nlearner='fmu'\nlearner_options={method='ilc_reference'}\n"
                                  "[[method]]\nname='ilc_py'\nlearner='ilc_reference'\n", iters=4)
    folder = RunFolder(root)
    for a, b in (("py", "c"), ("ilc_py", "ilc_c")):
        for j in range(1, 5):
            pa, pb = folder.read_iteration(a, j), folder.read_iteration(b, j)
            assert np.max(np.abs(pa["x_r"] - pb["x_r"])) < 1e-9, (a, j)
        ea = [it["e_rms"] for it in m["methods"][a]["iterations"]]
        eb = [it["e_rms"] for it in m["methods"][b]["iterations"]]
        assert np.allclose(ea, eb, rtol=1e-9) and eb[-1] < eb[0] / 20

