"""What earlier runs teach the offline DNN: the references their learners converged to. The iteration each
learning method of a run kept (its final_iteration) is a pair (measured x, played x_r) of the same closed loop,
which is what the DNN is trained on ([dnn] from_runs; `reflearn train --from-runs`).

Only the kept iteration of a method with a learner is taken: its x is close to the task's x_d, so its features
are those a desired trajectory of that kind gives the DNN (dnn.features), and its x_r is the reference the
learner found for it. A first trial's pair (PID, a generator alone) and the earlier iterations of a learner are
of the same loop but far from any x_d a user asks for, and they outweigh the DNN's own training runs: measured
on the nominal task table (each row trained on the other rows' runs), every method's kept iteration gave a worse
first trial than the learners' alone on 5 of 6 rows (docs/tasks.md). A run is read as data only (run_folder:
JSON, CSV, numpy files without pickles) and taken only when it was recorded on the same plant, with the same
parameters, at the same sample time as the model is trained for; a method that played a feedforward u_ff is
left out (its x is not the closed loop's answer to x_r alone)."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .dnn.data import data_hash
from .dnn.store import plant_identity
from .registry import NO_LEARNER
from .results import read_given_signals, safe_name
from .run_folder import RunFolderError, plant_fmu, read_run_metrics, read_scenario
from .scenario import MAX_CSV_BYTES

MAX_SAMPLES = 1_000_000     # of all runs' pairs: about 40 s of training on 2 cores


@dataclass
class Experience:
    """The pairs of some runs, laid out as dnn.data.collect's {"x": [...], "x_r": [...]}, and where they came from."""
    x: list = field(default_factory=list)
    x_r: list = field(default_factory=list)
    sources: list = field(default_factory=list)      # "RUN/METHOD/iter_NNN.csv" per pair

    def as_data(self) -> dict:
        return {"x": list(self.x), "x_r": list(self.x_r)}

    def key(self) -> dict:
        """What the pairs add to a model's key: their digest and count (not the folders' paths: moving a run
        folder leaves the model as it is)."""
        return {"sha256": data_hash(self.as_data()), "iterations": len(self.x),
                "samples": int(sum(len(a) for a in self.x))}


def _comparable(parameters: dict, seed_name: str | None) -> dict:
    """Parameters as compared between a run and a model: the noise seed (a fresh one every iteration) left out,
    numbers as floats (TOML's 3000 and 3000.0 are the same gain)."""
    return {k: float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v
            for k, v in parameters.items() if k != seed_name}


def _check_plant_fmu(run_dir: Path, scenario, plant, identity: dict) -> None:
    """RunFolderError unless the run was recorded on `plant`'s FMU (`identity`: its dnn.store.plant_identity)."""
    where = run_dir / "scenario.json"
    if scenario.plant is None:
        raise RunFolderError(f"{where}: a run without a [plant] (a real stage's trial folder): its recordings "
                             f"are not of {plant.path.name}")
    if plant_identity(plant_fmu(scenario.plant)) != identity:
        raise RunFolderError(f"{where}: recorded on another plant FMU ({scenario.plant.fmu}, here {plant.path})")


def _check_parameters(run_dir: Path, scenario, method, plant) -> None:
    """RunFolderError unless `method` of the run ran with `plant`'s parameters."""
    where = run_dir / "scenario.json"
    seed = plant.profile.noise_seed
    run_params = _comparable({**scenario.plant.parameters, **method.parameters}, seed)
    ours = _comparable(plant.parameters, seed)
    if run_params != ours:
        differ = sorted(k for k in set(run_params) | set(ours) if run_params.get(k) != ours.get(k))
        said = lambda p, k: repr(p[k]) if k in p else "its start value"  # noqa: E731
        raise RunFolderError(f"{where}: method {method.name!r} ran with other plant parameters ("
                             + ", ".join(f"{k} = {said(run_params, k)}, here {said(ours, k)}" for k in differ) + ")")


def _kept_file(folder: Path, entry) -> Path | None:
    """The iteration file of a method's kept iteration (metrics.json final_iteration); None if it kept none."""
    j = int(entry.final_iteration or 0)
    if j < 1:
        return None
    return next((p for p in (folder / f"iter_{j:03d}.npz", folder / f"iter_{j:03d}.csv") if p.exists()), None)


def _pair(path: Path, step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, x_r, u_ff) of one iteration file, checked: finite, at `step`."""
    try:
        cols = read_given_signals(path, MAX_CSV_BYTES, ("time", "x_r", "x"))
    except (OSError, ValueError) as e:
        raise RunFolderError(f"{path}: {e}") from None
    t, x, x_r = cols["time"], cols["x"], cols["x_r"]
    u_ff = cols.get("u_ff", np.zeros_like(t))
    if len(t) < 100 or not (len(x) == len(x_r) == len(t)) or not all(np.all(np.isfinite(a)) for a in (t, x, x_r)):
        raise RunFolderError(f"{path}: needs at least 100 rows of finite time, x_r, x")
    dt = np.diff(t)
    if np.max(np.abs(dt - step)) > 1e-6 * step:
        raise RunFolderError(f"{path}: recorded at {np.median(dt):g} s, the model is trained at {step:g} s")
    return x, x_r, u_ff


def read_experience(run_dirs, plant, log=print) -> Experience:
    """The pairs of the kept iteration of every method with a learner of `run_dirs` (run folders of `reflearn
    run`, `reflearn tasks` or `reflearn sweep`) recorded on `plant` (a wiring.Plant). A folder that is not such a
    run, has no such iteration, was recorded on another plant or at another sample time is refused
    (RunFolderError naming the file and what differs). Past MAX_SAMPLES in all, every k-th pair is kept (the
    earliest first). The prototype that chose the kept iteration over the first and the kept one (on the nominal
    table, leaving one row out): 1.5x the training time for the first too, better on one row of three."""
    out, identity = Experience(), plant_identity(plant.path)
    for run_dir in map(Path, run_dirs):
        scenario, metrics = _read_run(run_dir, "a run folder of `reflearn run`")
        if scenario.axes.multi:
            raise RunFolderError(f"{run_dir / 'scenario.json'}: a scan of the axes {', '.join(scenario.axes.names)}: "
                                 "its pairs are not of a single-axis DNN")
        _check_plant_fmu(run_dir, scenario, plant, identity)
        _add_kept(out, run_dir, scenario, metrics, plant.step, lambda m: _check_parameters(run_dir, scenario, m, plant),
                  log)
    return _thinned(out, log)


def read_trial_experience(trial_dirs, sample_time: float, log=print) -> Experience:
    """The pairs of the kept trial of every method with a learner of `trial_dirs` (folders of `reflearn trial`:
    a real stage's own trials, `trial.training`'s DNN fine-tuned on them), each a pair of the stage's recorded x
    and the x_r its wave generator played. A folder that is not a single-axis trial folder, was played at
    another table rate than `sample_time` or holds no learner's trial is refused (RunFolderError). Which stage
    played it the folder cannot tell: the same stage's trials are the user's to give."""
    out = Experience()
    for trial_dir in map(Path, trial_dirs):
        scenario, metrics = _read_run(trial_dir, "a trial folder of `reflearn trial`")
        where = trial_dir / "scenario.json"
        if scenario.trial is None:
            raise RunFolderError(f"{where}: a run of a plant FMU, not a stage's trials: train the plant's DNN with "
                                 "`reflearn train SCENARIO --from-runs` and no --from-recordings")
        if scenario.axes.multi:
            raise RunFolderError(f"{where}: trials of a scan ({', '.join(scenario.axes.names)}): their pairs are not "
                                 "of a single-axis DNN")
        if abs(scenario.trial.sample_time - sample_time) > 1e-12 * sample_time:
            raise RunFolderError(f"{where}: its tables were played at {scenario.trial.sample_time:g} s, the model is "
                                 f"trained at {sample_time:g} s")
        _add_kept(out, trial_dir, scenario, metrics, sample_time, lambda m: None, log)
    return _thinned(out, log)


def _read_run(folder: Path, what: str):
    if not folder.is_dir():
        raise RunFolderError(f"{folder}: not a folder ({what})")
    return read_scenario(folder), read_run_metrics(folder)


def _add_kept(out: Experience, folder: Path, scenario, metrics, step: float, check, log) -> None:
    """The kept iteration of each method with a learner and no feedforward of one folder, into `out`
    (check(method): raises RunFolderError for a method that may not be used)."""
    specs = {m.name: m for m in scenario.methods}
    before = len(out.x)
    for name, entry in metrics.methods.items():
        if name not in specs:
            raise RunFolderError(f"{folder / 'metrics.json'}: method {name!r} is not in its scenario.json")
        check(specs[name])
        if specs[name].learner == NO_LEARNER:
            continue                    # a first trial: not a reference a learner converged to
        path = _kept_file(folder / safe_name(name), entry)
        if path is None:
            continue
        x, x_r, u_ff = _pair(path, step)
        if np.any(u_ff != 0):
            continue                    # a feedforward method: its x is not the closed loop's answer to x_r
        out.x.append(x)
        out.x_r.append(x_r)
        out.sources.append(str(path))
    if len(out.x) == before:
        raise RunFolderError(f"{folder}: no kept iteration to learn from (iter_NNN.csv or .npz of a method "
                             "with a learner and without feedforward)")
    log(f"  {folder}: {len(out.x) - before} iterations")


def _thinned(found: Experience, log) -> Experience:
    """At most MAX_SAMPLES samples: every k-th pair when there are more (training time grows with them)."""
    total = sum(len(a) for a in found.x)
    if total <= MAX_SAMPLES:
        return found
    k = -(-total // MAX_SAMPLES)
    log(f"  {total} samples in {len(found.x)} iterations: every {k}th iteration kept ({MAX_SAMPLES} at most)")
    return Experience(found.x[::k], found.x_r[::k], found.sources[::k])
