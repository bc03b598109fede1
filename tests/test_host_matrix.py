"""Every export form, loaded by each host with nothing set by hand, on a stage in um at 10 kHz and a stage in
metres at 20 kHz, from a run that reset its plant and from one that never did: the host learns or replays as our
master did, repetition by repetition.

Forms: the player FMU (--reference fmu, FMI 2 and 3), the replay system (--system ssp, osp), the learner FMU
(--learner fmu, FMI 2 and 3) and the learning system (--system ssp|osp --learner). Hosts: fmpy (a host loop
written as a user would: instantiate, initialise, copy outputs to inputs, doStep; and simulate_ssp) and libcosim
(an execution built from the FMUs, from_ssp_file, from_osp_config_file; libcosimpy loads FMI 2 only).
A standalone FMU goes beside the run's plant FMU with the run's parameters as start values, both in the plant's
units (--plant-units on the stage in metres).

What the master did, per form and run:
- a replay of a reset run: the kept iteration, once (the player holds its last row after it);
- a replay of a run never reset: the kept reference played again and again, the run's return move between
  (the player's repeat and gap), which is what our master's never-reset loop (continuous.Stream) gives it;
- the learning loop of a run never reset: the run's iterations;
- the learning loop of a reset run: a host never resets its plant, so it is the master's run of the same
  scenario never reset (this task ends where it starts: no return move), whose iteration 1 is the reset run's.

Tolerances: 1e-6 relative per repetition (sample 0, which libcosim cannot observe, from the master); fmpy's
simulate_ssp 1 % (its connectors start at 0 and its results come one step late). What each cell measured:
`pytest -q -n 0 -s tests/test_host_matrix.py | grep "host matrix"` (docs/other-hosts.md has the table).
"""
import json
import zipfile

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from reflearn import scenario
from reflearn.axes import SINGLE
from reflearn.continuous import Stream
from reflearn.export import learner as lx, reference as rx, system as sx
from reflearn.master import run_scenario
from reflearn.metrics import tracking_metrics
from reflearn.roles import Command
from reflearn.run_folder import load_reference
from reflearn.wiring import make_plant
from conftest import libcosim_observe

SCENARIO = """
[run]
name = "m"
iterations = 4
out = "{out}"
reset = {reset}
return_time = {return_time}
[plant]
fmu = "bundled:{stage}"
{plant}
[trajectory]
{trajectory}
[[method]]
name = "Online-RBFNN"
generator = "identity"
learner = "rbfnn"
learner_options = {{ alpha = 880.0, K = 0.04 }}
"""
METHOD = "Online-RBFNN"
STAGES = {      # name: (bundled stage, [plant] lines, step [s], um per the stage's position unit)
    "um_10kHz": ("PiezoStage", "", 1e-4, 1.0),
    "m_20kHz": ("VendorStage", 'step = 5e-5\nparameters = { Ts = 5e-5 }\nmap = { x_r = "setpoint", x = "position" }',
                5e-5, 1e6),
}
SINE = 'kind = "sine"\nwave = { frequency = 50, amplitude = 10, periods = 4 }'     # ends where it starts
MOVE = 'kind = "csv"\nfile = "{move}"'      # a move from 0 to 30 um: the return move is as long
MODES = {       # run.reset, run.return_time [s], the task
    "reset": ("true", 0.0, SINE), "back_to_back": ("false", 0.0, SINE), "never_reset": ("false", 0.02, MOVE)}


def _move_csv(path):
    """0.2 s: 20 ms at rest at 0, a 100 ms minimum-jerk move to 30 um, then at rest there."""
    from reflearn.signals import minimum_jerk_shape
    t = np.arange(2001) * 1e-4
    x_d = 30.0 * minimum_jerk_shape(np.clip((t - 0.02) / 0.1, 0.0, 1.0))
    np.savetxt(path, np.column_stack([t, x_d]), delimiter=",", header="time,x_d", comments="", fmt="%.12g")
    return path


@pytest.fixture(scope="module")
def runs(fmus, tmp_path_factory):
    """(stage, mode) -> the finished run folder, for every stage and mode."""
    root = tmp_path_factory.mktemp("matrix")
    move = _move_csv(root / "move.csv")
    out = {}
    for stage, (fmu, plant, _, _) in STAGES.items():
        for mode, (reset, return_time, task) in MODES.items():
            path = root / f"{stage}_{mode}.toml"
            path.write_text(SCENARIO.format(out=root / f"{stage}_{mode}", reset=reset, return_time=return_time,
                                            stage=fmu, plant=plant, trajectory=task.replace("{move}", str(move))))
            out[stage, mode] = run_scenario(scenario.load(str(path)), quiet=True).resolve()
    return out


def _master_e_rms(run_dir):
    return [i["e_rms"] for i in json.loads((run_dir / "metrics.json").read_text())["methods"][METHOD]["iterations"]]


def _played_again(kept) -> np.ndarray:
    """Our master's never-reset loop playing the kept reference `kept.repetitions` times, the run's return move
    between, from the run's noise seed: e_rms per repetition."""
    plant = make_plant(kept.plant)
    stream = Stream(plant, SINGLE, kept.gap)
    seed = {plant.profile.noise_seed: kept.noise_seed} if kept.noise_seed is not None else None
    outs = [stream.play(Command(kept.x_r, None), seed if j == 0 else None) for j in range(kept.repetitions)]
    return np.array([tracking_metrics(o["x"], kept.x_d)["e_rms"] for o in outs])


def expected(runs, stage, mode, form):
    """What the master did for this form on this run: (e_rms per repetition, samples per repetition, gap)."""
    run = runs[stage, mode]
    if form.startswith(("player", "replay")):
        kept = load_reference(run)
        if kept.gap is None:
            return np.array([kept.e_rms]), len(kept.t), 0
        return _played_again(kept), len(kept.t), kept.gap
    start = load_reference(run, 1)
    master_run = runs[stage, "back_to_back"] if mode == "reset" else run
    return np.array(_master_e_rms(master_run)), len(start.t), start.gap or 0


# ---- the hosts ----

def _slave(path: str, name: str):
    md = read_model_description(path)
    cls = FMU2Slave if md.fmiVersion.startswith("2") else FMU3Slave
    fmu = cls(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName=name)
    fmu.instantiate()
    if md.fmiVersion.startswith("2"):
        fmu.setupExperiment(startTime=0.0)
        get, put = fmu.getReal, fmu.setReal
    else:
        get, put = fmu.getFloat64, fmu.setFloat64
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu, {v.name: v.valueReference for v in md.modelVariables}, get, put


def fmpy_loop(fmus: dict, links: list, observe: tuple, samples: int, step: float) -> np.ndarray:
    """A host loop in fmpy as a user writes it, nothing set: at each t_k the outputs are copied along `links`
    [(from FMU, variable, to FMU, variable)], `observe` (FMU, variable) is read, then every FMU steps."""
    slaves = {name: _slave(str(path), name) for name, path in fmus.items()}
    x = np.empty(samples)
    for k in range(samples):
        for a, av, b, bv in links:
            (_, va, get, _), (_, vb, _, put) = slaves[a], slaves[b]
            put([vb[bv]], get([va[av]]))
        fmu, v, get, _ = slaves[observe[0]]
        x[k] = get([v[observe[1]]])[0]
        for fmu, _, _, _ in slaves.values():
            fmu.doStep(k * step, step)
    for fmu, _, _, _ in slaves.values():
        fmu.terminate()
        fmu.freeInstance()
    return x


def _libcosim_observe(ex, observe: tuple, samples: int) -> np.ndarray:
    """libcosim's x at t_1 .. t_samples-1 of `observe` (instance, variable); NaN at t_0."""
    idx = ex.slave_index_from_instance_name(observe[0])
    vr = {v.name.decode(): v.reference for v in ex.slave_variables(idx)}[observe[1]]
    return libcosim_observe(ex, idx, vr, samples)


def libcosim_loop(fmus: dict, links: list, observe: tuple, samples: int, step: float) -> np.ndarray:
    """The same system as an execution built in libcosim: the FMUs as local slaves, the links connected."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimSlave import CosimLocalSlave
    ex = CosimExecution.from_step_size(step_size=int(round(step * 1e9)))
    idx = {name: ex.add_local_slave(local_slave=CosimLocalSlave(fmu_path=str(path), instance_name=name))
           for name, path in fmus.items()}
    refs = {name: {v.name.decode(): v.reference for v in ex.slave_variables(i)} for name, i in idx.items()}
    for a, av, b, bv in links:
        ex.connect_real_variables(idx[a], refs[a][av], idx[b], refs[b][bv])
    return _libcosim_observe(ex, observe, samples)


def libcosim_file(path, observe: tuple, samples: int) -> np.ndarray:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    log_output_level(CosimLogLevel.ERROR)
    ex = (CosimExecution.from_ssp_file(str(path)) if path.suffix == ".ssp"
          else CosimExecution.from_osp_config_file(str(path.parent)))
    return _libcosim_observe(ex, observe, samples)


def fmpy_ssp(path, observe: tuple, samples: int, step: float) -> np.ndarray:
    """fmpy's simulate_ssp with nothing set (no parameter_set): row k holds the values after the step from t_k."""
    from fmpy.ssp.simulation import simulate_ssp
    res = simulate_ssp(str(path), stop_time=(samples - 1) * step - step / 2, step_size=step)
    return np.concatenate([[np.nan], res[f"{observe[0]}.{observe[1]}"][: samples - 1]])


# ---- the forms ----

CELLS = [("player_fmi2", "fmpy"), ("player_fmi2", "libcosim"), ("player_fmi3", "fmpy"),
         ("replay_ssp", "fmpy"), ("replay_ssp", "libcosim"), ("replay_osp", "libcosim"),
         ("learner_fmi2", "fmpy"), ("learner_fmi2", "libcosim"), ("learner_fmi3", "fmpy"),
         ("learning_ssp", "fmpy"), ("learning_ssp", "libcosim"), ("learning_osp", "libcosim")]


def _standalone(run, form: str, tmp, version: int, metres: bool):
    """The exported FMU of a standalone form and the run's plant with its parameters as start values, in the
    plant's units: ({name: path}, links, the plant's position variable)."""
    if form.startswith("player"):
        component, fmu = "player", rx.export_reference(run, "fmu", tmp / f"player{version}.fmu",
                                                       fmi_version=version, plant_units=metres)
        kept = load_reference(run)
    else:
        component, fmu = "learner", lx.export_learner(run, tmp / f"learner{version}.fmu", fmi_version=version,
                                                      plant_units=metres)
        kept = load_reference(run, 1)
    wiring = sx.plant_wiring(kept)
    plant = sx.plant_with_start_values(rx.plant_fmu(kept.plant, version), kept.parameters, tmp / f"plant{version}.fmu")
    links = [(component, sig, "plant", var) for sig, var, _ in wiring.links]
    x_var = wiring.outputs[0][0]
    if component == "learner":
        links.append(("plant", x_var, "learner", "x"))
    return {component: fmu, "plant": plant}, links, x_var


def host_x(run, form: str, host: str, tmp, samples: int, step: float, metres: bool) -> np.ndarray:
    """The plant's position (in its own unit) at each of `samples` samples, the form run by the host."""
    kind = form.split("_")[1]
    if kind.startswith("fmi"):
        fmus, links, x_var = _standalone(run, form, tmp, int(kind[3]), metres)
        loop = fmpy_loop if host == "fmpy" else libcosim_loop
        return loop(fmus, links, ("plant", x_var), samples, step)
    out = tmp / ("system.ssp" if kind == "ssp" else "osp")
    path = (sx.export_system(run, kind, out) if form.startswith("replay")
            else sx.export_learning_system(run, kind, out))
    x_var = sx.plant_wiring(load_reference(run)).outputs[0][0]
    if host == "fmpy":
        return fmpy_ssp(path, ("plant", x_var), samples, step)
    return libcosim_file(path, ("plant", x_var), samples)


@pytest.mark.parametrize("form,host", CELLS)
@pytest.mark.parametrize("mode", ["reset", "never_reset"])
@pytest.mark.parametrize("stage", list(STAGES))
def test_the_host_runs_the_export_as_the_master_did(runs, in_tmp, stage, mode, form, host):
    _, _, step, per_unit = STAGES[stage]
    run = runs[stage, mode]
    master, period, gap = expected(runs, stage, mode, form)
    n = len(master)
    x = host_x(run, form, host, in_tmp, n * (period + gap) - gap, step, stage == "m_20kHz") * per_unit
    x_d = load_reference(run, 1).x_d
    if np.isnan(x[0]):
        x[0] = _sample_0(runs, stage, mode, form)
    ours = np.array([tracking_metrics(x[j * (period + gap):j * (period + gap) + period], x_d)["e_rms"]
                     for j in range(n)])
    tolerance = 0.01 if form.endswith("ssp") and host == "fmpy" else 1e-6
    deviation = np.max(np.abs(ours / master - 1))
    print(f"host matrix: {stage} {mode} {form} {host}: max |host / master - 1| = {deviation:.2g} over {n}")
    assert deviation < tolerance, (ours, master)
    if form.startswith("learn"):
        assert master[-1] < 0.1 * master[0]          # it learns


def _sample_0(runs, stage, mode, form):
    """The position before any step (the stage at rest, its first noise sample), as the master recorded it."""
    from reflearn.results import RunFolder
    run = runs[stage, "back_to_back" if mode == "reset" and form.startswith("learn") else mode]
    return RunFolder(run).read_iteration(METHOD, 1)["x"][0]


def test_a_player_from_a_run_never_reset_repeats_its_table(runs, in_tmp):
    """The player's start values say repeat = 1 and the run's return move as gap, its DefaultExperiment spans
    the run's repetitions. Played so, the first repetition (from rest, not from the stage the run left) is worse
    than the run's kept iteration, and from the second on the stage tracks as well or better (measured: 0.048,
    then 0.0090, 0.0092, 0.0093 um against the kept 0.0145: the reference played after itself, not after the
    iteration before it)."""
    run = runs["um_10kHz", "never_reset"]
    kept = load_reference(run)
    path = rx.export_reference(run, "fmu", in_tmp / "p.fmu")
    md = read_model_description(str(path))
    starts = {v.name: v.start for v in md.modelVariables}
    assert (starts["repeat"], starts["gap"]) == ("1", "200") and kept.gap == 200       # return_time 0.02 s
    span = (4 * (len(kept.t) + 200) - 200 - 1) * 1e-4
    assert abs(float(md.defaultExperiment.stopTime) - span) < 1e-12
    again = _played_again(kept)
    assert again[0] > 2 * kept.e_rms and np.all(again[1:] < 1.1 * kept.e_rms), (again, kept.e_rms)
    with zipfile.ZipFile(rx.export_reference(runs["um_10kHz", "reset"], "fmu", in_tmp / "r.fmu")) as z:
        assert 'name="repeat"' in z.read("modelDescription.xml").decode()
    reset_md = read_model_description(str(in_tmp / "r.fmu"))
    assert {v.name: v.start for v in reset_md.modelVariables}["repeat"] == "0"


def test_the_player_in_the_plants_units_from_the_command_line(runs, in_tmp, capsys):
    """`--reference fmu --plant-units` on the stage in metres: the player's x_r in m, its table in m, shown in um
    (displayUnit, as the learner's in m); the flag is refused with a table format (exit 2) and the system exports,
    which put the player in the plant's units."""
    from reflearn.cli import main
    run = runs["m_20kHz", "reset"]
    assert main(["export", str(run), "--reference", "fmu", "--plant-units", "--fmi-version", "3",
                 "--out", "p.fmu"]) == 0
    md = read_model_description("p.fmu")
    assert md.fmiVersion == "3.0" and {v.name: v.unit for v in md.modelVariables}["x_r"] == "m"
    for path in ("p.fmu", lx.export_learner(run, in_tmp / "l.fmu", plant_units=True)):       # shown in um
        md = read_model_description(str(path))
        shown = {v.name: v.displayUnit for v in md.modelVariables if v.unit == "m"}
        assert shown and set(shown.values()) == {"um"}, (path, shown)
        metre = next(u for u in md.unitDefinitions if u.name == "m")
        assert [(d.name, d.factor) for d in metre.displayUnits] == [("um", 1e6)]
    kept = load_reference(run)
    with zipfile.ZipFile("p.fmu") as z:
        row = z.read("resources/reference.csv").decode().splitlines()[1].split(",")
    assert abs(float(row[1]) - kept.x_r[0] * 1e-6) < 1e-15
    from reflearn.transfer import TransferError, read_source
    with pytest.raises(TransferError, match="x_r is in m .exported with --plant-units"):
        read_source("p.fmu", None, None)
    for extra in (["--reference", "csv"], ["--system", "ssp"]):
        assert main(["export", str(run), *extra, "--plant-units", "--out", "x.out"]) == 2
        assert "--plant-units is for --learner fmu and --reference fmu" in capsys.readouterr().err


def test_a_run_folder_whose_return_time_is_no_whole_number_of_samples_is_refused(runs, in_tmp):
    import shutil
    from reflearn.run_folder import RunFolderError
    run = in_tmp / "run"
    shutil.copytree(runs["um_10kHz", "never_reset"], run)
    path = run / "scenario.json"
    data = json.loads(path.read_text())
    data["run"]["return_time"] = 0.00015
    path.write_text(json.dumps(data))
    with pytest.raises(RunFolderError, match=r"scenario.json: run.return_time: 0.00015 s is not a whole number"):
        rx.export_reference(run, "fmu", in_tmp / "p.fmu")
