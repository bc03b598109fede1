"""The commands `reflearn trial start | update | status | excite`.

start   SCENARIO --out DIR     the first reference of each method (its generator's x_r, through the
                               learner's start) as wave-generator files, and the learner's state
update  DIR RECORDING          one recorded trial: read, check, align, metrics (Eqs. 39-42), the
                               learner's update, the next reference (clamped to the stage's limits)
status  DIR                    where each method stands: trials done, best, what to play next
excite  SCENARIO --out DIR     the NURBS excitation references of [dnn] (x_r = x_d) for training the
                               DNN from recordings (`reflearn train SCENARIO --from-recordings DIR`)

Exit status: 0 done; 1 refused (bad recording, duplicate, old trial: DIR is left as it was);
3 the method stopped (the error grew): the next reference is the best so far.
"""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import registry, scenario
from ..dnn.generator import DnnGenerator
from ..loop import LearningLoop
from ..roles import Command, IterationRecord
from ..metrics import run_metrics
from ..results import IterationMetrics, MethodResult, RunMetrics, atomic_write_text, write_json, write_npz, write_signals
from ..per_axis import PerAxisGenerator
from ..scenario import Scenario, ScenarioError, TrialSpec, recorded_axes
from ..dnn.data import SCAN_TRAINING, training_trajectory
from ..continuous import task_join_error, tell_back_to_back
from ..wiring import Prepared, make_learner, make_trajectory
from . import limits, recording, tables
from .state import DERIVED, FORMAT, TrialError, TrialFolder, learner_state

STOPPED = 3
EXCITE_FORMAT = "reflearn-excite/1"


def _say(msg: str) -> None:
    print(msg, flush=True)


def load_trial_scenario(path, overrides=()) -> Scenario:
    resolved = scenario.load(path, list(overrides))
    if resolved.trial is None:
        raise ScenarioError(path, "trial", "missing section [trial]: `reflearn trial` needs the stage's sample time, "
                            "recording columns and limits")
    if resolved.plant is not None:      # its FMU, step_timeout and limits would be silently ignored
        raise ScenarioError(path, "plant", "a trial scenario drives a real stage through its wave generator and "
                            "recorder ([trial]); [plant] (an FMU) is not used there: remove it")
    return resolved


def _prepare(resolved: Scenario, x_r: np.ndarray) -> tuple[tables.Table, list, limits.Clamped]:
    """The table of reference x_r ((N, axes) for a scan: each axis clamped to [trial.limits])."""
    trial = resolved.trial
    clamped, where = limits.clamp(x_r, trial.sample_time, trial.limits.stroke, trial.limits.max_rate,
                                  axes=resolved.axes)
    table, text = tables.make_table(clamped, trial)
    return table, text, where


def _write_reference(folder: TrialFolder, resolved, method: str, trial_no: int, x_r: np.ndarray, note: str):
    """The reference's tables (one per axis); returns the table, where it was clamped, and the files, the
    .txt of each axis first."""
    table, text, where = _prepare(resolved, x_r)
    stem = folder.reference_stem(method, trial_no)
    paths = tables.write(stem.parent, stem.name, table, text, resolved.trial,
                         {"method": method, "trial": trial_no, "note": note, "clamped": where.describe(),
                          "play_cycles": tables.played_cycles(resolved.trial)}, resolved.axes)
    return table, where, paths


def _play(paths, axes, trial=None) -> str:
    """What to play: the table, or each axis's table on its axis's wave generator (a cyclic trial's so many
    times back to back)."""
    what = str(paths[0]) if not axes.multi else " and ".join(f"{p} on axis {a}" for p, a in zip(paths, axes.names))
    n = 1 if trial is None else tables.played_cycles(trial)
    if n == 1:
        return what
    return (f"{what} {n} times back to back, the recorder capturing all {n} ({trial.settle_cycles} settling, "
            f"{trial.cycles} averaged)")


def _positions(sig: dict, axes) -> np.ndarray:
    """The measured positions of resampled recording signals (or an iteration file's): (N,) or (N, axes)."""
    return axes.stack([sig[r.measured] for r in recorded_axes(axes)])


def _columns(rec, signals) -> str:
    names = [repr(rec.columns[s]) for s in signals if s in rec.columns]
    return f"column {names[0]}" if len(names) == 1 else f"columns {', '.join(names)}"


# ---------------- start ----------------

def start(scenario_path, out, model=None, overrides=(), then: bool = True) -> int:
    """`trial start`; then: say the `trial update` to run next (not when `trial run` goes on by itself)."""
    resolved = load_trial_scenario(scenario_path, overrides)
    ts = resolved.trial.sample_time
    folder = TrialFolder(out)
    if folder.exists():
        raise TrialError(f"{folder.root}: already holds a trial ({_where_text(folder)}): "
                         "go on with `reflearn trial update`, or start in another --out")
    axes = resolved.axes
    t, x_d = make_trajectory(resolved.trajectory, ts, scenario_path)
    if tables.played_cycles(resolved.trial) > 1 and task_join_error(x_d, 0):
        raise ScenarioError(scenario_path, "trial.cycles", f"the task ends at {np.ravel(x_d[-1])[0]:.6g} um and starts "
                            f"at {np.ravel(x_d[0])[0]:.6g} um: a table played back to back would jump between cycles; "
                            "a cyclic trial needs a task that ends where it starts (a periodic one, "
                            "trajectory.wave.steady = true, or one from rest to rest)")
    first_refs = {}
    for i, method in enumerate(resolved.methods):
        usable = registry.trial_generators()
        if method.generator not in usable:
            raise ScenarioError(scenario_path, f"method[{i}].generator", f"{method.generator!r}: a stage driven "
                                f"through its wave generator takes x_r only (generator {', '.join(usable)})")
        entry = registry.LEARNERS.get(method.learner)
        if entry is not None and not entry.trial:
            raise ScenarioError(scenario_path, f"method[{i}].learner", f"{method.learner} ({entry.doc}) cannot learn "
                                "from trials: a stage driven through its wave generator takes x_r only")
        generator = _generator(method, model, resolved, scenario_path, i)
        learner = _learner(method, resolved, scenario_path)
        command = learner.start(t, x_d, generator.generate(t, x_d))
        first_refs[method.name] = (learner, command)
    folder.root.mkdir(parents=True, exist_ok=True)
    write_npz(folder.root / "trajectory.npz", {"t": t, "x_d": x_d})
    write_json(folder.root / "scenario.json", resolved.to_dict())
    lines = []
    for method in resolved.methods:
        name = method.name
        learner, command = first_refs[name]
        table, where, paths = _write_reference(folder, resolved, name, 1, command.x_r, "first reference")
        entry = MethodResult(trials=[])
        if registry.generator(method.generator).prepares == "inverse":
            entry.model = str(Path(_model_dir(method, model, scenario_path, 0)).resolve())
        state = {"method": name, "trials_done": 0, "status": "learning", "message": "", "best": None,
                 "recordings": [], "entry": entry.to_json(), "next_clamped": where.to_json()}
        folder.commit(name, state, {"x_r_next": table.core, "best_x_r": table.core}, learner.state())
        lines.append(f"{name}: play {_play(paths, axes, resolved.trial)} ({len(table.values)} samples at {1 / ts:g} Hz, "
                     f"{table.lead_in} lead-in, {table.lead_out} lead-out; {where.describe()})")
    _derive(folder, resolved)
    write_json(folder.meta_path, {"format": FORMAT, "scenario": resolved.to_dict(),
                                  "scenario_sha256": resolved.digest(), "sample_time": ts, "samples": len(t),
                                  "methods": [m.name for m in resolved.methods]})
    for line in lines:
        _say(line)
    if then:
        _say(f"then: reflearn trial update {folder.root} RECORDING" + ("" if len(lines) == 1 else " --method NAME"))
    return 0


def _learner(method, resolved: Scenario, file):
    """The method's learner; a model-based one of a cyclic trial told that the table is played back to back with
    no gap between its cycles (continuous.tell_back_to_back), as a continuous run's is: the cycles averaged are
    in the periodic steady state, not a trial from rest."""
    trial = resolved.trial
    learner = make_learner(method, trial.sample_time, file, resolved.axes)
    if tables.played_cycles(trial) > 1 and not resolved.axes.multi:
        tell_back_to_back(learner, 0, trial.cycles, trial.settle_cycles)
    return learner


def _model_dir(method, model, file, i, axes=None):
    d = model or method.model
    if not d:
        per_axis = (" (a model folder per axis: " + ", ".join(f"DIR/model/{a}" for a in axes.names) + ")"
                    if axes and axes.multi else "")
        raise ScenarioError(file, f"method[{i}].model", "generator 'dnn' on a real stage needs its model: write the "
                            "excitation tables with `reflearn trial excite SCENARIO --out DIR`, record them, train with "
                            f"`reflearn train SCENARIO --from-recordings DIR` and give DIR/model{per_axis} with --model "
                            "(or method.model)")
    return d


def _generator(method, model, resolved, file, i):
    """The method's generator on a real stage: the DNN from a model folder trained on recordings (none is
    trained here: there is no plant to collect data on), the others as reflearn.registry makes them."""
    entry, axes = registry.generator(method.generator), resolved.axes
    if entry.prepares != "inverse":
        return entry.build(Prepared(method), resolved, _Stage(resolved.trial.sample_time), file)
    if axes.multi:
        d = Path(_model_dir(method, model, file, i, axes))
        missing = [a for a in axes.names if not (d / a / "model.json").exists()]
        if missing:
            raise ScenarioError(file, f"method[{i}].model", f"{d}: no model of axis {', '.join(missing)} "
                                f"({', '.join(str(d / a) for a in missing)}): a scan's DNN is a model folder per axis, from "
                                "`reflearn train SCENARIO --from-recordings DIR` (DIR/model) or `reflearn train` on a "
                                "scenario that simulates the stage")
        return PerAxisGenerator(axes, [DnnGenerator(d / a) for a in axes.names])
    return DnnGenerator(_model_dir(method, model, file, i))


@dataclass
class _Stage:
    """What a generator's maker reads of a stage driven through its wave generator: its sample time."""
    step: float


# ---------------- update ----------------

def _pick_method(meta: dict, method: str | None, root) -> str:
    names = meta["methods"]
    if method is None:
        if len(names) > 1:
            raise TrialError(f"{root}: holds methods {', '.join(names)}: say which one this recording is of with --method")
        return names[0]
    if method not in names:
        raise TrialError(f"{root}: no method {method!r} (methods: {', '.join(names)})")
    return method


def _full(core: np.ndarray, table: tables.Table) -> np.ndarray:
    return tables.with_leads(core, table.lead_in, table.lead_out)


def update(root, recording_path, method: str | None = None) -> int:
    folder = TrialFolder(root)
    meta = folder.meta()
    with folder.lock():
        resolved = Scenario.from_dict(meta["scenario"], folder.meta_path)
        _settle(folder, resolved)
        try:
            return _update(folder, meta, resolved, Path(recording_path), method)
        except BaseException:       # nothing of a trial it did not commit stays (state.py)
            folder.remove_uncommitted(meta["methods"])
            raise


def _settle(folder: TrialFolder, resolved: Scenario) -> None:
    """The folder at its committed trials (state.py): what an interrupted update left of a trial it did not
    commit removed, and the derived files written again where they do not show the committed states."""
    names = [m.name for m in resolved.methods]
    removed = folder.remove_uncommitted(names)
    if removed:
        _say(f"{folder.root}: removed {len(removed)} file{'s' if len(removed) != 1 else ''} of a trial an "
             "interrupted update did not commit")
    if not folder.derived_current(names):
        stale = (folder.root / DERIVED).exists()        # none in a folder from before derived.json: no message
        _derive(folder, resolved)
        if stale:
            _say(f"{folder.root}: wrote its metrics and report again (an update was interrupted after its commit)")


def _derive(folder: TrialFolder, resolved: Scenario) -> None:
    """What the committed states show, written from them: each method's final_reference.csv (its best
    reference), metrics.json, and once a trial is done report.md and its plots; derived.json, naming the
    states, last."""
    t, _ = folder.trajectory()
    axes, done = resolved.axes, 0
    for m in resolved.methods:
        state = folder.state(m.name)
        done = max(done, state["trials_done"])
        if state["trials_done"]:
            best = folder.arrays(m.name, state)["best_x_r"]
            write_signals(folder.method_dir(m.name) / "final_reference.csv",
                          {"time": t, **axes.named_columns(reference=best, feedforward=np.zeros_like(best))})
    _write_metrics(folder, resolved)
    if done:
        _write_report(folder, resolved)
    folder.mark_derived([m.name for m in resolved.methods])


def _update(folder: TrialFolder, meta: dict, resolved: Scenario, path: Path, method: str | None) -> int:
    trial = resolved.trial
    axes = resolved.axes
    name = _pick_method(meta, method, folder.root)
    state = folder.state(name)
    k = state["trials_done"] + 1
    expects = f"{folder.root} expects the recording of trial {k} of {name} (play {_tables(folder, name, k, axes)})"
    if state["status"] != "learning":
        raise TrialError(f"{folder.root}: {name} has {state['status']} after trial {state['trials_done']} "
                         f"({state['message']}); its last reference is the best so far: "
                         f"{_tables(folder, name, k, axes)}. Start again with `reflearn trial start`")
    arrays = folder.arrays(name, state)
    ts = trial.sample_time
    table = tables.Table(np.array([]), int(round(trial.lead_in / ts)), int(round(trial.lead_out / ts)), ts)
    table.values = _full(arrays["x_r_next"], table)
    rec, al, sig, data_sha, cycles = _checked_recording(folder, name, k, path, state, table, trial, expects, axes)
    spec = resolved.method(name)
    t, x_d = folder.trajectory()
    x = _positions(sig, axes)
    m = run_metrics(axes, x, x_d)
    if not np.isfinite(m["e_rms"]):
        raise rec.error("x", f"the error overflows (e_rms {m['e_rms']}) though every value is finite: check "
                        "the position column's unit and scale (trial.recording.x)")
    recorded = {"trial": k, "file": str(path.resolve()), "sha256": rec.sha256, "data_sha256": data_sha}
    if cycles is not None:
        recorded["cycles"] = _cycles_info(cycles, trial, axes, x_d)
        m["e_rms_cycle"] = recorded["cycles"]["e_rms_per_cycle"][-1]
    outcome = _learn(spec, resolved, state, arrays, k, t, x_d, table.core, x, m, path, rec)
    paths, where = _record_trial(folder, resolved, name, state, arrays, outcome, recorded, al, rec, t, x_d,
                                 table.core, x, m)
    return _say_outcome(name, k, m, al, rec, outcome, paths, where, axes, trial, recorded.get("cycles"))


def trial_tables(folder, name, k, axes) -> dict[str, Path]:
    """The .txt wave-generator table(s) of trial k of method `name`, by axis."""
    stem = folder.reference_stem(name, k)
    return {a: stem.parent / f"{s}.txt" for a, s in zip(axes.names, tables.stems(stem.name, axes))}


def _tables(folder, name, k, axes) -> str:
    """The .txt table(s) of trial k, as a message says them."""
    return " and ".join(map(str, trial_tables(folder, name, k, axes).values()))


def _checked_recording(folder, name, k, path, state, table, trial, expects, axes):
    """The recording of trial k, read, checked (new, long enough, aligned, not saturated, not an
    older trial's) and resampled onto the reference's samples: (rec, alignment, signals, digest, cycles).
    A cyclic trial's signals are the mean of its averaged cycles, `cycles` the positions of every cycle
    ((N,) or (N, axes) each; None for a settling cycle the recording does not cover; `cycles` None for a
    trial played once)."""
    rec = recording.read(path, trial.recording)
    for used in state["recordings"]:
        if used["sha256"] == rec.sha256:
            raise TrialError(f"{path}: the same file as the recording of trial {used['trial']} ({used['file']}); {expects}")
    ts, n = trial.sample_time, tables.played_cycles(trial)
    played = tables.as_played(table.core, table.lead_in, table.lead_out, ts, n)
    recording.check_length(rec, (len(table.core) * (n - trial.settle_cycles) - 1) * ts)
    al = _align_to_this_trial(folder, name, k, rec, played, trial, expects, axes)
    recording.check_saturation(rec, al, played.values, ts, trial.saturation_time, axes)
    sig, cycles = _resampled(rec, al, played, n, trial.settle_cycles, axes)
    data_sha = recording.data_digest(sig)
    _check_positions_are_new(folder, name, k, rec, sig, expects, axes)
    for used in state["recordings"]:
        if used["data_sha256"] == data_sha:
            raise TrialError(f"{path}: the same data as the recording of trial {used['trial']} ({used['file']}); {expects}")
    return rec, al, sig, data_sha, cycles


def _resampled(rec, al, played: tables.Table, n: int, settle: int, axes) -> tuple[dict, list | None]:
    """The recording at the played table's samples: (its signals, None) for a table played once; for one
    played n times back to back, (each signal's mean over the cycles after the `settle` first, the positions of
    every cycle, None for a settling cycle the recording does not cover: a recorder started after the wave
    generator misses the first's start)."""
    if n == 1:
        return recording.resample(rec, al, played.core_times()), None
    times = played.core_times().reshape(n, -1)
    sigs = []
    for c in range(n):
        try:
            sigs.append(recording.resample(rec, al, times[c]))
        except recording.RecordingError:
            if c >= settle:
                raise
            sigs.append(None)
    kept = sigs[settle:]
    mean = {key: np.mean([sg[key] for sg in kept], axis=0) for key in kept[0]}
    return mean, [None if sg is None else _positions(sg, axes) for sg in sigs]


def _cycles_info(cycles: list, trial, axes, x_d) -> dict:
    """What a cyclic trial's cycles say: the e_rms of each (the settling ones first; None where not recorded)
    and the noise left in their mean, from the averaged cycles' spread at each sample (the sensor's noise and
    any drift between cycles) over sqrt(cycles)."""
    kept = np.stack(cycles[trial.settle_cycles:])
    spread = float(np.sum(np.mean(np.var(kept, axis=0, ddof=1), axis=0))) if len(kept) > 1 else float("nan")
    return {"played": len(cycles), "settle": trial.settle_cycles, "averaged": len(kept),
            "e_rms_per_cycle": [None if c is None else float(run_metrics(axes, c, x_d)["e_rms"]) for c in cycles],
            "noise_in_mean_um": float(np.sqrt(spread / len(kept))) if len(kept) > 1 else None}


@dataclass
class _Outcome:
    status: str            # learning, stopped or converged
    message: str
    next_x_r: np.ndarray   # the reference to play next
    best: dict             # {"trial", "e_rms"}
    best_x_r: np.ndarray
    learner: object


def _learn(spec, resolved, state, arrays, k, t, x_d, played, x, m, path, rec) -> _Outcome:
    """The next reference after trial k, as the learning loop (reflearn.loop) decides it: the learner's
    update, or the best so far when the error grew beyond trial.max_growth or the learner stopped, or this
    one when it converged."""
    trial, axes = resolved.trial, resolved.axes
    measured = _columns(rec, [r.measured for r in recorded_axes(axes)])
    learner = _learner(spec, resolved, "trial.json")
    learner.set_state(learner_state(state, arrays))
    best = state["best"]
    loop = LearningLoop(learner, resolved.run.threshold, trial.max_growth, "trial.max_growth",
                        best=None if best is None else (best["trial"], {"e_rms": best["e_rms"]},
                                                        Command(arrays["best_x_r"])),
                        unit="trial", measure="contour e_rms" if axes.multi else "e_rms")
    o = loop.after(IterationRecord(k, t, x_d, played, None, x, m))
    j, best_m, best_command = loop.best
    best = {"trial": j, "e_rms": best_m["e_rms"]}
    message = ""
    if o.status == "converged":
        message = f"{o.reason} in trial {k}; kept this reference"
    elif o.status == "stopped":
        message = (f"{path}: {measured}: {o.reason}; the next reference is the best so far, of trial {j} "
                   f"(e_rms {best['e_rms']:.4g} um)")
    return _Outcome(o.status, message, o.command.x_r, best, best_command.x_r, learner)


def _record_trial(folder, resolved, name, state, arrays, o: _Outcome, recorded, al, rec, t, x_d, played, x, m):
    """Trial k into DIR: its signals, the next reference, the final reference, then the state
    (atomically, last), metrics.json and the report. Returns the next reference's files."""
    k, axes = recorded["trial"], resolved.axes
    folder.run_folder(resolved.run.signals).write_iteration(name, k, t, x_d, played, None, x, axes)
    next_table, where, paths = _write_reference(folder, resolved, name, k + 1, o.next_x_r,
                                                f"after trial {k}" if o.status == "learning" else o.message)
    info = {**recorded, "offset_s": al.offset, "lag_samples": al.lag, "aligned_on": _aligned_on(rec, al),
            "recording_sample_time": rec.sample_time, "match_rms_um": al.residual_rms,
            "next_clamped": where.to_json(), "next_reference": str(paths[0].relative_to(folder.root))}
    entry = MethodResult.from_json(state["entry"])
    entry.iterations.append(IterationMetrics.from_tracking(m))
    entry.trials = (entry.trials or []) + [info]
    entry.final_iteration = o.best["trial"]
    entry.status = {"learning": "running", "stopped": "stopped", "converged": "converged"}[o.status]
    if o.message:
        entry.message = o.message
    new_state = {**state, "trials_done": k, "status": o.status, "message": o.message, "best": o.best,
                 "recordings": state["recordings"] + [recorded], "entry": entry.to_json(),
                 "next_clamped": where.to_json()}
    new_state.pop("learner", None)
    folder.commit(name, new_state, {"x_r_next": next_table.core, "best_x_r": o.best_x_r},
                  o.learner.state() if o.status == "learning" else learner_state(state, arrays))
    try:
        _derive(folder, resolved)
    except OSError as e:        # the trial is committed and its next table written: not a failed update
        print(f"reflearn trial update: trial {k} of {name} is learnt and committed, but its report could not be "
              f"written ({e.strerror or e}); `reflearn trial status {folder.root}` writes it again",
              file=sys.stderr)
    return paths, where


def _say_outcome(name, k, m, al, rec, o: _Outcome, paths, where, axes, trial, cycles=None) -> int:
    side = "after" if al.offset > 0 else "before" if al.offset < 0 else "with"
    per_axis = "".join(f"; {a}: e_rms {ma['e_rms']:.4g} um" for a, ma in m.get("axes", {}).items())
    if cycles:
        noise = cycles["noise_in_mean_um"]
        per_axis += (f"; the mean of {cycles['averaged']} cycles (the last one's e_rms {m['e_rms_cycle']:.4g} um"
                     + ("" if noise is None else f", the noise left in the mean {noise * 1e3:.3g} nm") + ")")
    _say(f"{name} trial {k}: {'contour ' if axes.multi else ''}e_rms {m['e_rms']:.4g} um, e_max {m['e_max']:.4g} um, "
         f"e_raver {m['e_raver']:.4g} %{per_axis}  "
         f"(trigger offset {al.offset * 1e3:+.4g} ms: the recorder started {side} the wave generator; aligned on "
         f"{_aligned_on(rec, al)!r})")
    if o.status == "learning":
        _say(f"next: play {_play(paths, axes, trial)} ({where.describe()})")
        return 0
    if o.status == "converged":
        _say(f"{name} converged: {o.message}; {_play(paths, axes, trial)} is the same reference")
        return 0
    print(f"reflearn trial update: {o.message}: play {_play(paths, axes, trial)}", file=sys.stderr)
    return STOPPED


def _align_to_this_trial(folder, name, k, rec, table, trial, expects, axes) -> recording.Alignment:
    """The trigger offset of a recording of trial k. With a recorded set point, the set point must
    be trial k's reference; one that is an older trial's reference is refused as such."""
    ts = trial.sample_time
    try:
        al, failed = recording.align(rec, table.values, ts, trial.trigger_window, trial.recording.offset, axes), None
    except recording.RecordingError as e:
        al, failed = None, e
    if "x_r" not in rec.signals:
        if failed:
            raise failed
        return al
    res_um = trial.table_resolution * tables.um_per_unit(trial)
    tol = max(10 * res_um, 1e-6 * float(np.ptp(table.values)), 1e-9)
    if al is not None and al.residual_rms <= tol:
        return al
    run = folder.run_folder()
    n = tables.played_cycles(trial)
    for j in range(k - 1, 0, -1):
        signals = _iteration(run, name, j)
        old = tables.as_played(axes.stack([signals[s.reference] for s in axes.signals]), table.lead_in,
                               table.lead_out, ts, n)
        try:
            al_j = recording.align(rec, old.values, ts, trial.trigger_window, axes=axes)
        except recording.RecordingError:
            continue
        if al_j.residual_rms <= tol:
            try:
                mean, _ = _resampled(rec, al_j, old, n, trial.settle_cycles, axes)
                same = np.max(np.abs(_positions(mean, axes) - _positions(signals, axes))) < 1e-6
            except recording.RecordingError:
                same = False
            what = (f"the same data as the recording of trial {j}" if same
                    else f"the set point recorded is the reference of trial {j}, an older trial")
            raise TrialError(f"{rec.path}: {_columns(rec, al_j.channels)}: {what}; {expects}")
    if failed:
        raise failed
    raise rec.error("x_r", f"the set point recorded differs from the reference of trial {k} by {al.residual_rms:.4g} "
                    f"um rms (more than {tol:.3g} um) at the best trigger offset {al.offset * 1e3:+.4g} ms: not a "
                    "recording of this reference")


def _iteration(run, name: str, j: int) -> dict:
    """Trial j's iteration file of method `name`, or a TrialError naming it where it is damaged."""
    try:
        signals = run.read_iteration(name, j)
        if not all(len(v) == len(next(iter(signals.values()))) for v in signals.values()):
            raise ValueError("columns of different lengths")
        return signals
    except (OSError, ValueError, KeyError) as e:
        raise TrialError(f"{run.iteration_csv(name, j)}: damaged: {' '.join(str(e).split())[:200]}") from None


def _aligned_on(rec, al) -> str:
    return "trial.recording.offset" if al.channel == "fixed" else ", ".join(rec.columns[c] for c in al.channels)


def _check_positions_are_new(folder, name, k, rec, sig, expects, axes):
    """Refuse positions identical to an earlier trial's (the same data exported again)."""
    run = folder.run_folder()
    x = _positions(sig, axes)
    for j in range(k - 1, 0, -1):
        if np.max(np.abs(x - _positions(_iteration(run, name, j), axes))) < 1e-6:
            raise TrialError(f"{rec.path}: {_columns(rec, [r.measured for r in recorded_axes(axes)])}: the same "
                             f"positions as trial {j}, an older trial; {expects}")


# ---------------- metrics, report, status ----------------

def _write_metrics(folder: TrialFolder, resolved: Scenario) -> None:
    methods = {m.name: MethodResult.from_json(folder.state(m.name)["entry"]) for m in resolved.methods}
    folder.run_folder().write_metrics(RunMetrics(
        name=resolved.run.name, description=resolved.run.description, scenario_sha256=resolved.digest(),
        plant="a real stage (trials from recordings)", step=resolved.trial.sample_time,
        samples=int(len(folder.trajectory()[0])), noise_floor_rms=None, methods=methods))


def _write_report(folder: TrialFolder, resolved: Scenario) -> None:
    from ..report import write_report       # deferred: matplotlib, only when a report is written
    path = write_report(folder.root)
    names = resolved.axes.names if resolved.axes.multi else ()
    per_axis = "".join(f" e_rms {a} [um] |" for a in names)
    lines = ["", "## Trials", "",
             f"| method | trial | recording | trigger offset [ms] | aligned on | {'contour ' if names else ''}e_rms [um] |"
             f"{per_axis} next reference |",
             "|---" * (7 + len(names)) + "|"]
    notes = []
    for m in resolved.methods:
        entry = MethodResult.from_json(folder.state(m.name)["entry"])
        for info, it in zip(entry.trials or [], entry.iterations):
            clamped = limits.Clamped.from_json(info["next_clamped"])
            cells = "".join(f" {it.axes[a].e_rms:.4g} |" for a in names)
            lines.append(f"| {m.name} | {info['trial']} | {Path(info['file']).name} | {info['offset_s'] * 1e3:+.4g} | "
                         f"{info['aligned_on']} | {it.e_rms:.4g} |{cells} {info['next_reference']} |")
            if clamped.any:
                notes.append(f"- {m.name}, reference after trial {info['trial']}: {clamped.describe()}")
    n = tables.played_cycles(resolved.trial)
    if n > 1:
        notes.insert(0, f"Each trial played its table {n} times back to back ({resolved.trial.settle_cycles} to settle, "
                     f"then {resolved.trial.cycles} averaged): e_rms is that of their mean, which the learner "
                     "learnt from; metrics.json's trials hold each cycle's e_rms and the noise left in the mean.")
    lines += [""] + (notes or ["No reference was clamped to the stage's limits."]) + [""]
    atomic_write_text(path, path.read_text() + "\n".join(lines))


def _where_text(folder: TrialFolder) -> str:
    meta = folder.meta()
    parts = []
    for name in meta["methods"]:
        st = folder.state(name)
        parts.append(f"{name}: {st['trials_done']} trials, {st['status']}")
    return "; ".join(parts)


def status(root) -> int:
    folder = TrialFolder(root)
    meta = folder.meta()
    resolved = Scenario.from_dict(meta["scenario"], folder.meta_path)
    try:
        with folder.lock():
            _settle(folder, resolved)
    except TrialError:          # an update is running: it settles the folder itself
        _say(f"{folder.root}: an update is running; showing the last committed trial")
    trial = resolved.trial
    _say(f"{folder.root}: {resolved.run.name}, reference of {meta['samples']} samples at "
         f"{1 / meta['sample_time']:g} Hz, lead-in {trial.lead_in * 1e3:g} ms, trigger window "
         f"+-{trial.trigger_window * 1e3:g} ms")
    for name in meta["methods"]:
        st = folder.state(name)
        k = st["trials_done"]
        best = st["best"]
        entry = MethodResult.from_json(st["entry"])
        last = entry.iterations[-1].e_rms if entry.iterations else None
        line = f"  {name}: {k} trial{'s' if k != 1 else ''} done, {st['status']}"
        if last is not None:
            what = "contour e_rms" if resolved.axes.multi else "e_rms"
            line += f"; last {what} {last:.4g} um, best {best['e_rms']:.4g} um (trial {best['trial']})"
            if entry.iterations[-1].axes:
                line += "; last per axis: " + ", ".join(f"{a} {it.e_rms:.4g} um"
                                                        for a, it in entry.iterations[-1].axes.items())
        _say(line)
        nxt = _tables(folder, name, k + 1, resolved.axes)
        if st["status"] == "learning":
            _say(f"    expects the recording of trial {k + 1}: play {nxt}, then "
                 f"`reflearn trial update {folder.root} RECORDING{' --method ' + name if len(meta['methods']) > 1 else ''}`")
        else:
            _say(f"    {st['message']}")
            _say(f"    its best reference: {nxt} (also {folder.method_dir(name) / 'final_reference.csv'})")
        clamped = limits.Clamped.from_json(st["next_clamped"])
        if clamped.any:
            _say(f"    next reference {clamped.describe()}")
    return 0


# ---------------- excitation for the offline DNN ----------------

def excite(scenario_path, out, overrides=()) -> int:
    """The excitation tables of [dnn] (NURBS seeds, durations; x_r = x_d) in OUT, and excite.json. For a scan,
    each seed's 2-D NURBS (dnn.data.SCAN_TRAINING, as the simulated DNN per axis trains on) as one table per
    axis, played together and recorded into one recording."""
    resolved = load_trial_scenario(scenario_path, overrides)
    trial, cfg, axes = resolved.trial, resolved.dnn, resolved.axes
    ts = trial.sample_time
    out = Path(out)
    if (out / "excite.json").exists():
        raise TrialError(f"{out}: already holds excitation tables (excite.json): use another --out")
    if cfg.family != "nurbs":
        raise TrialError(f"{scenario_path}: dnn.family = {cfg.family!r} trains on a simulated plant only (its band "
                         "is drawn from the identified loop); a real stage's excitation tables are the NURBS of "
                         "dnn.family = 'nurbs'")
    what = "2-D NURBS" if axes.multi else "NURBS"
    entries, arrays = [], {}
    for seed in cfg.train_seeds:
        _, x = training_trajectory(seed, cfg.train_duration, ts, axes)
        table, text, where = _prepare(resolved, x)
        stem = f"seed_{int(seed):04d}"
        paths = tables.write(out, stem, table, text, trial, {"seed": int(seed), "clamped": where.describe()}, axes)
        arrays[f"x_r_{int(seed)}"] = table.core
        played = {"tables": [p.name for p in paths[:len(axes.names)]]} if axes.multi else {"table": paths[0].name}
        entries.append({"seed": int(seed), **played, "recording": f"recordings/{stem}.csv",
                        "clamped": where.to_json()})
        _say(f"{_play(paths, axes)}: {what} seed {seed}, {cfg.train_duration:g} s ({where.describe()})")
    write_npz(out / "excite.npz", arrays)
    write_json(out / "excite.json", {"format": EXCITE_FORMAT, "scenario_sha256": resolved.digest(),
                                     "sample_time": ts, "duration": cfg.train_duration, "trial": trial.to_dict(),
                                     **({"axes": list(axes.names)} if axes.multi else {}), **training_runs(axes),
                                     "tables": entries})        # one axis: excite.json as before scans
    (out / "recordings").mkdir(exist_ok=True)
    play = ("each seed's tables together (" + ", ".join(f"seed_NNNN_{a}.txt on axis {a}" for a in axes.names)
            + ", one trigger), save its one recording with the columns of all axes" if axes.multi
            else "each table, save its recording")
    _say(f"play {play} as {out / 'recordings'}/seed_NNNN.csv (or .mat), then: "
         f"reflearn train {scenario_path} --from-recordings {out}")
    return 0


def training_runs(axes) -> dict:
    """What a scan's excitation is beyond [dnn] (the 2-D NURBS's band): in excite.json and the models' key."""
    return {"training_runs": SCAN_TRAINING} if axes.multi else {}


def excitation_data(resolved: Scenario, root, log=print) -> tuple[list[dict], list[dict]]:
    """The DNN's training data from the recordings of `trial excite`'s tables: one {"x": [...], "x_r": [...]}
    per axis, on the reference's sample grid (each recording aligned to its tables with one trigger offset),
    and one record per recording: seed, file, sha256, trigger offset."""
    root = Path(root)
    path = root / "excite.json"
    if not path.exists():
        raise TrialError(f"{root}: no excite.json: write the excitation tables with `reflearn trial excite`")
    meta = json.loads(path.read_text())
    if meta.get("format") != EXCITE_FORMAT:
        raise TrialError(f"{path}: format {meta.get('format')!r}, expected {EXCITE_FORMAT!r}")
    trial, axes = resolved.trial, resolved.axes
    if trial is None or abs(meta["sample_time"] - trial.sample_time) > 1e-15:
        raise TrialError(f"{path}: tables at sample time {meta['sample_time']} s, the scenario's trial.sample_time is "
                         f"{trial.sample_time} s")
    tabled_axes, runs = meta.get("axes", ["x"]), training_runs(axes).get("training_runs")
    again = "write its tables with `reflearn trial excite` into another folder"
    if list(tabled_axes) != list(axes.names):
        raise TrialError(f"{path}: tables of axes {', '.join(tabled_axes)}; the scenario's trajectory "
                         f"({resolved.trajectory.kind}) has axes {', '.join(axes.names)}: {again}")
    if meta.get("training_runs") != runs:
        raise TrialError(f"{path}: tables of 2-D NURBS with {meta.get('training_runs')}; a scan's training runs are "
                         f"{runs} (dnn.data.SCAN_TRAINING): {again}")
    ts = meta["sample_time"]
    tabled = TrialSpec.from_dict(meta["trial"], path, "trial.")      # [trial] as the tables were written
    lead_in, lead_out = int(round(tabled.lead_in / ts)), int(round(tabled.lead_out / ts))
    with np.load(root / "excite.npz", allow_pickle=False) as z:
        cores = {k: np.array(z[k]) for k in z.files}
    data, used = [{"x": [], "x_r": []} for _ in axes.names], []
    for e in meta["tables"]:
        stem = Path(e["recording"]).stem
        played = " and ".join(e.get("tables") or [e["table"]])     # one axis: "table"
        found = sorted(p for p in (root / "recordings").glob(f"{stem}.*") if not p.name.startswith("."))
        if not found:
            raise TrialError(f"{root / 'recordings' / stem}.csv: missing: the recording of {played} "
                             f"(seed {e['seed']})")
        rec_path = found[0]
        core = cores[f"x_r_{e['seed']}"]
        table = tables.Table(np.array([]), lead_in, lead_out, ts)
        table.values = _full(core, table)
        rec = recording.read(rec_path, trial.recording)
        recording.check_length(rec, (len(core) - 1) * ts)
        al = recording.align(rec, table.values, ts, tabled.trigger_window, trial.recording.offset, axes)
        recording.check_saturation(rec, al, table.values, ts, trial.saturation_time, axes)
        sig = recording.resample(rec, al, table.core_times())
        for k, r in enumerate(recorded_axes(axes)):
            data[k]["x"].append(sig[r.measured])
            data[k]["x_r"].append(axes.column(core, k))
        used.append({"seed": e["seed"], "file": str(rec_path), "sha256": rec.sha256,
                     "data_sha256": recording.data_digest(sig), "offset_s": al.offset,
                     "aligned_on": _aligned_on(rec, al)})
        log(f"  recording of seed {e['seed']}: {rec_path.name}, trigger offset {al.offset * 1e3:+.4g} ms "
            f"(aligned on {_aligned_on(rec, al)!r})")
    return data, used


# ---------------- the CLI ----------------

def command(args) -> int:
    try:
        if args.trial_command == "start":
            return start(args.scenario, args.out, args.model, args.set)
        if args.trial_command == "update":
            return update(args.dir, args.recording, args.method)
        if args.trial_command == "status":
            return status(args.dir)
        if args.trial_command == "run":
            from .device import command as run_command
            return run_command(args)
        return excite(args.scenario, args.out, args.set)
    except (recording.RecordingError, TrialError) as e:
        print(f"reflearn trial {args.trial_command}: error: {e}", file=sys.stderr)
        return 1


__all__ = ["start", "update", "status", "excite", "excitation_data"]
