"""The master: runs a scenario's methods, iteration by iteration, on the plant FMU.

For each method: the generator turns x_d into the first command; for j = 1..N the plant
is reset and stepped through the whole trajectory (or, with run.reset = false, runs on from the
last iteration: reflearn.continuous), the iteration is written to disk
with its metrics (Eqs. 39-42), and the learner computes the next command. A method
stops early when e_rms falls below the scenario's threshold (Section 5.3 iii) or when
its learner gives up; the best reference so far is kept either way.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from . import checkpoint
from .dnn.network import ModelError
from .fmi.component import FmuError
from .metrics import band_split, run_metrics
from .waves import scan_window
from .outputs import claim_run_folder
from .results import BackgroundWrites, IterationMetrics, MethodResult, RunFolder, RunMetrics, write_json, write_signals
from .continuous import Stream, return_samples, task_join_error, tell_back_to_back
from .loop import LearningLoop
from .roles import IterationRecord, LearnerFailed, LearningStopped, Plant
from .scenario import MethodSpec, Scenario, ScenarioError
from .transfer import TransferError
from .wiring import Prepared, make_generator, make_learner, make_plant, make_trajectory, prepare, run_fmus


METRICS_EVERY = 1.0     # [s] metrics.json is rewritten after an iteration at most this often while a method learns
# (and whenever it stops): its size grows with the iterations, so over a long run (1000 periods of a scan learnt
# per period) rewriting it after each one made an iteration cost 4x more at its end than at its start


class Progress:
    """One line per iteration; a tqdm bar when the output is a terminal."""

    def __init__(self, total: int, label: str, quiet: bool):
        self.quiet = quiet
        self.bar = None
        if not quiet and sys.stderr.isatty():
            from tqdm import tqdm
            self.bar = tqdm(total=total, desc=label, unit="iter", leave=True)
        self.label = label

    def update(self, j: int, m: dict, seconds: float):
        msg = f"e_rms={m['e_rms']:.4g} um e_max={m['e_max']:.4g} um"
        if "axes" in m:         # a scan: the contour error's, then each axis's e_rms
            msg = "contour " + msg + " (" + ", ".join(f"{a} {ma['e_rms']:.4g}" for a, ma in m["axes"].items()) + ")"
        if self.bar:
            self.bar.set_postfix_str(msg)
            self.bar.update(1)
        elif not self.quiet:
            print(f"  {self.label} iteration {j}: {msg} ({seconds:.2f} s)", file=sys.stderr, flush=True)

    def close(self):
        if self.bar:
            self.bar.close()


class MethodRun:
    """One method of a scenario: its learner, the command of the next iteration, the best so far,
    and its entry in metrics.json; started fresh or from its checkpoint."""

    def __init__(self, prepared: Prepared, resolved: Scenario, folder: RunFolder, metrics: RunMetrics, t, x_d,
                 plant: Plant, file, quiet=False):
        method = prepared.method           # with its identified model's path (wiring.prepare)
        self.prepared, self.method, self.resolved, self.folder, self.metrics = prepared, method, resolved, folder, metrics
        self.t, self.x_d, self.plant, self.file, self.quiet = t, x_d, plant, file, quiet
        self.name, self.axes = method.name, resolved.axes
        self.n_iter = method.iterations or resolved.run.iterations
        self.learner = make_learner(method, plant.step, file, resolved.axes, resolved.plant)
        self.learning = LearningLoop(self.learner, resolved.run.threshold)
        # the scan window of a triangle or sawtooth task (its metrics e_rms_window, e_max_window); None otherwise
        self.window = scan_window(resolved.trajectory.kind, resolved.trajectory.wave, plant.step)
        self.next_iteration = 1
        run = resolved.run    # a continuous run: one plant instance for all iterations, with its return moves
        self.stream = None if run.reset else Stream(plant, resolved.axes, return_samples(run.return_time, plant.step),
                                                    run.cycles, run.settle_cycles)
        if self.stream is not None and not resolved.axes.multi and hasattr(self.learner, "back_to_back"):
            tell_back_to_back(self.learner, self.stream.return_samples, run.cycles, run.settle_cycles)
            self.learner.guard.floor = metrics.noise_floor_rms or 0.0     # a long run at the floor is not diverging
        self.writes = BackgroundWrites()     # checkpoints, written while the plant runs the next iteration
        self.metrics_written = 0.0           # when metrics.json was last written (time.monotonic)
        self.log = checkpoint.IterationLog(folder, self.name)    # the checkpoints' per-iteration lists

    def _timed(self, part: str, t0: float) -> None:
        """Seconds of one part of an iteration (plant, metrics, write, learner, checkpoint): docs/speed.md."""
        if self.entry.iteration_parts is None:
            self.entry.iteration_parts = {}
        self.entry.iteration_parts.setdefault(part, []).append(time.perf_counter() - t0)

    def start(self) -> None:
        """Generator and learner.start: the command of iteration 1."""
        entry = self.entry = self.metrics.methods.setdefault(self.name, MethodResult())
        generator, stored = make_generator(self.prepared, self.resolved, self.plant, self.file)
        if stored is not None:
            entry.model = str(Path(stored.path).resolve())
            if stored.mismatch:
                entry.model_mismatch = stored.mismatch
        t0 = time.perf_counter()
        first = generator.generate(self.t, self.x_d)
        entry.generator_seconds = time.perf_counter() - t0
        entry.start = getattr(generator, "choice", None)       # a generator that chooses its start says which
        if entry.start and not self.quiet:
            print(f"  {self.name}: starts from {entry.start}", file=sys.stderr)
        for s in self.axes.signals:
            if first.u_ff is not None and s.feedforward not in self.plant.inputs:
                raise ScenarioError(self.file, f"plant.map.{s.feedforward}",
                                    f"method {self.name} needs a {s.feedforward} input, and the plant has none")
        self.command = self.learning.start(self.t, self.x_d, first)
        if hasattr(self.learner, "convergence"):      # a model-based learner: |Q(1 - L G)| from its model
            entry.convergence = self.learner.convergence()

    def restore(self, saved: dict) -> None:
        """Continue after the checkpointed iteration; the generator is not run again."""
        self.entry = self.metrics.methods[self.name] = saved["entry"]
        self.learner.set_state(saved["learner"])
        self.command, self.learning.best = saved["command"], saved["best"]
        self.next_iteration = saved["iteration"] + 1
        if saved.get("log"):            # where the checkpoint's log ends (checkpoint.load cut off what followed)
            self.log.lines, self.log.chain = saved["log"]
        if not self.quiet:
            print(f"  {self.name}: resuming after iteration {saved['iteration']}", file=sys.stderr)
        if self.stream is not None:
            self._restore_plant(saved)

    def _restore_plant(self, saved: dict) -> None:
        """A continuous run's plant brought back to its state after the checkpointed iteration: from the FMU state
        the checkpoint holds, or (an FMU that cannot serialize it) by playing the iterations done again."""
        k = saved["iteration"]
        if saved.get("plant") is not None and self.plant.can_serialize:
            self.plant.set_state(*saved["plant"], self._noise(1))
            self.stream.resume_after(self.folder.read_iteration(self.name, k))
            if not self.quiet:
                print(f"  {self.name}: the plant continues from its state after iteration {k} (the checkpoint's)",
                      file=sys.stderr)
            return
        done = [self.folder.read_iteration(self.name, i) for i in range(1, k + 1)]
        self.stream.replay(done, self._noise(1), self.quiet)

    def _noise(self, j: int) -> dict | None:
        """The noise-seed override of iteration j (run.fresh_noise), None without one; a continuous run
        takes iteration 1's: its noise runs on as one stream."""
        plant = self.plant
        if not self.resolved.run.fresh_noise or (self.stream is not None and j > 1):
            return None
        seed = plant.profile.noise_seed_for(plant.parameters, plant.variables, j)
        return None if seed is None else {plant.profile.noise_seed: seed}

    def _play(self, j: int, command, inputs: dict) -> tuple[dict, dict | None]:
        """The plant's outputs of iteration j, and in a continuous run of several cycles the last cycle's (the
        outputs are then the mean of the averaged cycles, what the learner learns from)."""
        if self.stream is None:
            return self.plant.simulate(inputs, overrides=self._noise(j)), None
        last, mean = self.stream.iteration(command, self._noise(j))
        return mean, last

    def iterate(self, j: int) -> dict:
        """Run iteration j on the plant, write it, keep the best; returns its metrics."""
        command, plant, axes = self.command, self.plant, self.axes
        inputs = axes.named_columns(reference=command.x_r) if command.u_ff is None else \
            axes.named_columns(reference=command.x_r, feedforward=command.u_ff)
        violation = plant.range_violation(inputs)
        if violation:
            raise LearningStopped(f"iteration {j}: {violation}")
        t0 = time.perf_counter()
        out, last = self._play(j, command, inputs)
        self._timed("plant", t0)
        self.writes.check()         # the previous iteration's checkpoint was written (or raise why not)
        t0 = time.perf_counter()
        self.x = axes.stack([out[s.measured] for s in axes.signals])
        m = run_metrics(axes, self.x, self.x_d, self.window)
        if last is not None and self.stream.cycles > 1:
            one = axes.stack([last[s.measured] for s in axes.signals])      # the last cycle's x
            m["e_rms_cycle"] = run_metrics(axes, one, self.x_d)["e_rms"]
        band = getattr(self.learner, "band_hz", 0.0)
        if band > 0 and not axes.multi:        # the error the learner can still learn, and the rest
            m.update(band_split(self.x, self.x_d, band, plant.step))
        if not np.isfinite(m["e_rms"]):
            maps = " and ".join(f"plant.map.{a}" for a in axes.names)
            raise FmuError(f"{plant.path.name}: {' and '.join(axes.names)} in um overflow{'' if axes.multi else 's'} "
                           f"(e_rms = {m['e_rms']}): check {maps}'s scale")
        has_true = all(s.true in out for s in axes.signals)
        true = run_metrics(axes, axes.stack([out[s.true] for s in axes.signals]), self.x_d) if has_true else None
        if true is not None:      # the noise-free position, for the record only: learners see x
            m.update({f"{k}_true": v for k, v in true.items()})
        self._timed("metrics", t0)
        t0 = time.perf_counter()
        self.folder.write_iteration(self.name, j, self.t, self.x_d, command.x_r, command.u_ff, self.x, axes)
        self.entry.iterations.append(IterationMetrics.from_tracking(m, true))
        self._timed("write", t0)
        return m

    @property
    def best(self) -> tuple | None:
        """(iteration, metrics, command) of the lowest e_rms so far (the learning loop's)."""
        return self.learning.best

    def decide(self, j: int, m: dict):
        """The learning loop's decision after iteration j (the learner's update timed), and metrics.json."""
        c = self.command
        t0 = time.perf_counter()
        outcome = self.learning.after(IterationRecord(j, self.t, self.x_d, c.x_r, c.u_ff, self.x, m),
                                      last=j == self.n_iter)
        if outcome.status == "learning":
            self._timed("learner", t0)
            c = self.entry.convergence        # a model-based learner's names its Q, which "auto" fits to trial 1
            if c and "q_cutoff_hz" in c:
                self.entry.convergence = self.learner.convergence()
        t0 = time.perf_counter()
        self.entry.final_iteration = self.best[0]
        if outcome.status != "learning" or time.monotonic() - self.metrics_written >= METRICS_EVERY:
            self.folder.write_metrics(self.metrics)
            self.metrics_written = time.monotonic()
        self.entry.iteration_parts["write"][-1] += time.perf_counter() - t0
        return outcome

    def save_checkpoint(self, j: int) -> None:
        """The checkpoint after iteration j, written in the background while the plant runs the next."""
        t0 = time.perf_counter()
        self._timed("checkpoint", t0)     # its place in the copy the checkpoint holds; the time below
        # only the entry is copied: the master changes it; state() and the commands are snapshots (roles.Learner)
        self.writes.submit(self._write_checkpoint, j, self.entry.snapshot(), self.learner.state(), self.command,
                           self.best, self._plant_state())
        self.entry.iteration_parts["checkpoint"][-1] = time.perf_counter() - t0

    def _plant_state(self) -> tuple[bytes, int] | None:
        """A continuous run's plant FMU state, taken now (the plant runs on), where the FMU can serialize it."""
        return self.plant.get_state() if self.stream is not None and self.plant.can_serialize else None

    def _write_checkpoint(self, j: int, entry, learner_state, command, best, plant) -> None:
        """checkpoint.save on the background thread; a failure names its iteration."""
        try:
            checkpoint.save(self.folder, self.name, j, entry, learner_state, command, best, plant, self.log)
        except OSError as e:
            e.checkpoint = j
            raise

    def loop(self) -> None:
        """Iterations until done, converged, stopped by the learner or failed by the plant."""
        entry = self.entry
        progress = Progress(self.n_iter, self.name, self.quiet)
        try:
            for j in range(self.next_iteration, self.n_iter + 1):
                t1 = time.perf_counter()
                m = self.iterate(j)
                if entry.iteration_seconds is None:
                    entry.iteration_seconds = []
                seconds = entry.iteration_seconds
                seconds.append(time.perf_counter() - t1)
                progress.update(j, m, seconds[-1])
                outcome = self.decide(j, m)
                seconds[-1] = time.perf_counter() - t1     # plant, results (metrics.json among them) and learner
                if outcome.status == "converged":
                    entry.status, entry.message = "converged", f"{outcome.reason} at iteration {j}"
                    break
                if outcome.status == "stopped":
                    raise LearningStopped(outcome.reason)
                if outcome.status == "learning":
                    self.command = outcome.command
                    self.save_checkpoint(j)
                    seconds[-1] = time.perf_counter() - t1     # and the checkpoint's hand-over
            else:
                entry.status = "done"
        except LearningStopped as e:      # nothing ran: a failure (exit 1), not a result
            entry.status = "stopped" if self.best else "failed"
            kept = f"kept the reference of iteration {self.best[0]} (e_rms {self.best[1]['e_rms']:.4g} um)" \
                if self.best else "nothing ran"
            entry.message = f"{e}; {kept}"
        except (FmuError, LearnerFailed, OSError) as e:   # the plant or a learner FMU failed, or the results could
            entry.status = "failed"                         # not be written (disk full)
            kept = f"; kept the reference of iteration {self.best[0]}" if self.best else ""
            what = "plant failed in" if isinstance(e, FmuError) else "cannot write the checkpoint of" \
                if hasattr(e, "checkpoint") else "cannot write the results of"
            done = getattr(e, "checkpoint", len(entry.iterations) + 1)
            if isinstance(e, LearnerFailed):         # in its update after the last iteration recorded
                what, done = "learner failed after", len(entry.iterations)
            entry.message = (f"{what} iteration {done}: {e}{kept}; "
                             f"`reflearn run SCENARIO --resume {self.folder.root}` retries from there")
            if not self.quiet:      # `reflearn run` names every failed method once more at the end
                print(f"reflearn: {self.name}: {entry.message}", file=sys.stderr)
        finally:
            progress.close()
            self._settle_writes()
            self.folder.write_metrics(self.metrics)

    def _settle_writes(self) -> None:
        """Wait for the checkpoints still being written; one that could not be fails the method."""
        try:
            self.writes.wait()
        except OSError as e:
            self.entry.status = "failed"
            j = getattr(e, "checkpoint", "?")
            self.entry.message = (f"cannot write the checkpoint of iteration {j}: {e}; `reflearn run SCENARIO "
                                  f"--resume {self.folder.root}` retries from the last one written")
            if not self.quiet:
                print(f"reflearn: {self.name}: {self.entry.message}", file=sys.stderr)

    def finish(self) -> None:
        """The best reference as final_reference.csv, and the final checkpoint."""
        self.writes.close()
        if self.best is None:
            return
        j, m, cmd = self.best
        u_ff = np.zeros_like(cmd.x_r) if cmd.u_ff is None else cmd.u_ff
        write_signals(self.folder.method_dir(self.name) / "final_reference.csv",
                      {"time": self.t, **self.axes.named_columns(reference=cmd.x_r, feedforward=u_ff)})
        if self.entry.status != "failed":     # a failed iteration is retried on resume from the last checkpoint
            try:
                state = self.learner.state()
            except LearnerFailed as e:        # the best reference is written; without its state no final checkpoint
                self.entry.status, self.entry.message = "failed", f"learner failed at the end: {e}"
                self.folder.write_metrics(self.metrics)
                return
            checkpoint.save(self.folder, self.name, len(self.entry.iterations), self.entry, state,
                            cmd, self.best, self._plant_state(), self.log, final=True)


def run_method(method: MethodSpec, resolved: Scenario, folder: RunFolder, metrics: RunMetrics, t, x_d,
               plant: Plant, file, quiet=False, saved: dict | None = None) -> MethodResult:
    """Run one method (or continue it from its checkpoint `saved`); returns its metrics entry."""
    if saved and saved["entry"].status in ("done", "converged", "stopped"):
        metrics.methods[method.name] = saved["entry"]          # finished before the interruption
        folder.write_metrics(metrics)
        return saved["entry"]
    try:        # what the method needs, made before its loop (a resumed one's generator has run: only the learner's)
        prepared = prepare(method, resolved, plant, x_d, file, generator=not saved)
    except (FmuError, ModelError) as e:     # a stale model, a failed training or identification run
        entry = metrics.methods[method.name] = MethodResult(status="failed", message=f"generator failed: {e}; nothing ran")
        folder.write_metrics(metrics)
        return entry
    run = MethodRun(prepared, resolved, folder, metrics, t, x_d, plant, file, quiet)
    try:
        if saved:
            try:
                run.restore(saved)
            except LearnerFailed as e:      # a learner FMU that cannot take its checkpointed state back
                run.entry.status, run.entry.message = "failed", f"learner failed on resume: {e}"
                folder.write_metrics(metrics)
                return run.entry
        else:
            try:
                run.start()
            except (FmuError, ModelError, TransferError, LearningStopped, LearnerFailed) as e:  # a generator that
                who = "learner" if isinstance(e, (LearningStopped, LearnerFailed)) else "generator"  # failed, or a
                #                                                           learner that cannot take the task or failed
                run.entry.status, run.entry.message = "failed", f"{who} failed: {e}; nothing ran"
                folder.write_metrics(metrics)
                return run.entry
        run.loop()
        run.finish()
        return run.entry
    finally:        # a learner FMU's instance (or its child process) goes with its method, not when collected
        if hasattr(run.learner, "close"):
            run.learner.close()


def run_scenario(resolved: Scenario, file="<scenario>", quiet=False, resume=False, force=False) -> Path:
    """Run every method of a resolved scenario; returns the run folder.

    resume: continue the run in resolved.run.out from its last finished iteration,
    after checking that neither the scenario nor an FMU changed and that every checkpoint
    matches its digests (before anything is written). The folder is locked while the run goes on.
    The folder must be new, empty or this run's (outputs.claim_run_folder; force: another run's, or a
    folder of other files)."""
    claim_run_folder(resolved.run.out, resolved.run.name, force)
    folder = RunFolder(resolved.run.out, resolved.run.signals)
    with folder.lock():
        base_plant = make_plant(resolved.plant, file=file, axes=resolved.axes)
        try:
            _run_methods(resolved, folder, base_plant, file, quiet, resume)
        finally:
            base_plant.close()
    from .report import write_report       # deferred: matplotlib, only once the run is done
    write_report(folder.root)
    return folder.root


def _run_methods(resolved: Scenario, folder: RunFolder, base_plant: Plant, file, quiet: bool, resume: bool) -> None:
    t, x_d = make_trajectory(resolved.trajectory, base_plant.step, file, base_plant.profile)
    identity = checkpoint.run_identity(resolved, {"plant": base_plant.path, **run_fmus(resolved, file)}, x_d)
    if not resolved.run.reset:
        try:
            why = task_join_error(x_d, return_samples(resolved.run.return_time, base_plant.step))
        except ValueError as e:
            why = str(e)
        if why:
            raise ScenarioError(file, "run.return_time", why)
    saved = {}
    if resume:
        checkpoint.check_identity(folder, identity, file)
        saved = {m.name: checkpoint.load(folder, m.name) for m in resolved.methods}
        for stale in folder.root.rglob(".*.tmp"):     # writes cut short by the interruption
            stale.unlink(missing_ok=True)
    if not resume:
        checkpoint.write_identity(folder, identity)
    write_json(folder.root / "scenario.json", resolved.to_dict())
    noise = base_plant.profile.noise_floor({**_start_values(base_plant), **resolved.plant.parameters}, resolved.axes)
    metrics = RunMetrics(name=resolved.run.name, description=resolved.run.description,
                         scenario_sha256=resolved.digest(), plant=str(base_plant.path.name), step=base_plant.step,
                         samples=len(t), noise_floor_rms=noise)
    folder.write_metrics(metrics)
    for method in resolved.methods:
        plant = base_plant if not method.parameters else make_plant(resolved.plant, method.parameters, file, resolved.axes)
        run_method(method, resolved, folder, metrics, t, x_d, plant, file, quiet, saved.get(method.name))
        if plant is not base_plant:
            plant.close()


def _start_values(plant: Plant) -> dict:
    out = {}
    for v in plant.md.modelVariables:
        if v.causality == "parameter" and v.start is not None:
            try:
                out[v.name] = float(v.start)
            except ValueError:
                pass
    return out
