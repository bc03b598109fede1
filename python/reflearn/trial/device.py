"""Trials played by the stage's controller itself (issue 29: the `command:` device) or by a plant FMU (`fmu:`):
`reflearn trial run` starts a trial folder (or continues one), then per trial has the device play the trial's
table(s) with its recorder armed and hand back the recording, and learns from it (`trial update`), until the
method converges or stops, or --trials trials were played.

A device is given as SPEC:

    command:PROGRAM ARG ...    a program of the user's, run once per trial (no shell: the words are split as a
                               shell would, then each placeholder is filled): {table} (one axis; {table_x},
                               {table_y} for a scan), {recording} (where it must write the recording), {trial}
                               (the trial's number, 1, 2, ...), {method}, {cycles} (how many times to play the
                               table back to back: 1, or a cyclic trial's trial.settle_cycles + trial.cycles, the
                               recorder capturing them all). scripts/simulated_stage.py is one:
                               command:python scripts/simulated_stage.py {table} {recording} --seed {trial}
    fmu:FMU                    a plant FMU played in this process (bundled:NAME or a path; an FMU with our
                               variable names: x_r, x, u, and y_r, y, u_y for a scan), never reset between
                               trials, as a stage is not: its FMU state is kept in DIR/device/stage.npz, so a
                               later `trial run` continues the stage where the last one left it. It records what
                               [trial.recording] names (time, x, x_r, u; y, y_r, u_y) in their units at the
                               table's rate from the table's first sample, as a CSV.

The trial folder stays the state. The device writes DIR/device/<method>_trial_NNN.partial<suffix>, renamed to
<method>_trial_NNN<suffix> once the program exited 0: a kill while it plays leaves no recording and the trial is
played again; a kill after it (before the update committed) leaves the recording, which the next `trial run`
learns from without playing the trial again; a recording `trial update` refuses is renamed
<method>_trial_NNN.refused<suffix>, and the next `trial run` plays that trial again. A trial is counted when
`trial update` committed it.
"""
from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .recording import RecordingError, write_recording
from .state import TrialError, TrialFolder

DEVICE_DIR = "device"


@dataclass(frozen=True)
class CommandDevice:
    words: tuple[str, ...]             # the program and its arguments, with placeholders
    timeout: float = 3600.0            # [s] one trial's play and recording, at most

    @classmethod
    def parse(cls, spec: str, timeout: float = 3600.0) -> "CommandDevice":
        kind, _, rest = spec.partition(":")
        if kind != "command" or not rest.strip():
            raise TrialError(f"--device {spec!r}: expected command:PROGRAM ARG ..., fmu:FMU or pi-gcs:HOST[:PORT]")
        try:
            words = tuple(shlex.split(rest))
        except ValueError as e:
            raise TrialError(f"--device {spec!r}: {e}") from None
        if not any("{recording}" in w for w in words):
            raise TrialError(f"--device {spec!r}: no {{recording}}: where would the program write the recording?")
        return cls(words, timeout)

    def argv(self, tables_: dict[str, Path], recording: Path, trial: int, method: str, cycles: int = 1) -> list[str]:
        """The program's words with the placeholders filled ({table} for one axis, {table_x}, {table_y})."""
        fill = {"recording": str(recording), "trial": str(trial), "method": method, "cycles": str(cycles),
                **{f"table_{a}": str(p) for a, p in tables_.items()}}
        if len(tables_) == 1:
            fill["table"] = str(next(iter(tables_.values())))
        try:
            return [w.format(**fill) for w in self.words]
        except (KeyError, IndexError, ValueError) as e:
            raise TrialError(f"--device: placeholder {e} is not one of {', '.join('{' + k + '}' for k in fill)}") \
                from None

    def play(self, tables_: dict[str, Path], recording: Path, trial: int, method: str, cycles: int = 1) -> None:
        """Run the program for one trial; the recording is at `recording` afterwards (TrialError otherwise)."""
        partial = recording.with_name(recording.stem + ".partial" + recording.suffix)
        partial.unlink(missing_ok=True)
        argv = self.argv(tables_, partial, trial, method, cycles)
        try:
            done = subprocess.run(argv, timeout=self.timeout, stdin=subprocess.DEVNULL)
        except FileNotFoundError:
            raise TrialError(f"--device: program {argv[0]!r} not found") from None
        except subprocess.TimeoutExpired:
            raise TrialError(f"--device: {argv[0]} did not finish trial {trial} within {self.timeout:g} s") from None
        if done.returncode != 0:
            raise TrialError(f"--device: {shlex.join(argv)} ended with exit status {done.returncode} in trial "
                             f"{trial}; nothing was learnt from it")
        if not partial.is_file() or partial.stat().st_size == 0:
            raise TrialError(f"--device: {argv[0]} exited 0 but wrote no recording at {partial}")
        os.replace(partial, recording)

    def dry(self, tables_: dict[str, Path], trial: int, method: str, cycles: int = 1) -> list[str]:
        """What play() would run (the table's path is that of the dry run's temporary copy)."""
        return [shlex.join(self.argv(tables_, Path(f"<recording of trial {trial}>"), trial, method, cycles))]

    def close(self) -> None:
        """Nothing to close: each trial's program has ended."""

    def prepare(self, resolved, root: Path) -> None:
        """Nothing to set up (the program is the user's) but a check: a cyclic trial's program is told its cycles."""
        from .tables import played_cycles
        n = played_cycles(resolved.trial)
        if n > 1 and not any("{cycles}" in w for w in self.words):
            raise TrialError(f"--device: a cyclic trial plays its table {n} times back to back (trial.settle_cycles + "
                             "trial.cycles), and the command has no {cycles} to tell its program so")


@dataclass
class FmuDevice:
    """fmu:FMU (the module's docstring): prepare() opens the FMU for the scenario's trials, play() plays one."""
    fmu: str
    plant: object = None
    state_path: Path | None = None
    running: bool = False
    resolved: object = field(default=None, repr=False)

    def prepare(self, resolved, root: Path) -> None:
        from ..fmi.component import FmuComponent, FmuError
        from ..fmi.isolation import IsolatedFmu
        from ..wiring import resolve_fmu
        trial, axes = resolved.trial, resolved.axes
        if trial.table_unit == "V":
            raise TrialError("--device fmu: plays position tables; trial.table_unit is 'V'")
        rec = trial.recording
        if "time" not in rec.columns and abs(rec.sample_time - trial.sample_time) > 1e-12 * trial.sample_time:
            raise TrialError(f"--device fmu: records at the table's rate ({trial.sample_time:g} s), and "
                             f"trial.recording.sample_time is {rec.sample_time:g} s with no time column")
        outputs = tuple(n for s in axes.signals for n in (s.measured, s.voltage))
        signals = dict(inputs=tuple(s.reference for s in axes.signals), outputs=outputs, required=axes.required())
        try:
            path = resolve_fmu(self.fmu)
            self.plant = (FmuComponent if self.fmu.startswith("bundled:") else IsolatedFmu)(path, **signals)
        except FmuError as e:
            raise TrialError(f"--device fmu:{self.fmu}: {e}") from None
        if abs(self.plant.step - trial.sample_time) > 1e-12 * trial.sample_time:
            raise TrialError(f"--device fmu:{self.fmu}: its step is {self.plant.step:g} s, the table's "
                             f"trial.sample_time {trial.sample_time:g} s")
        given = {"time", *signals["inputs"], *self.plant.outputs}     # what a recording of it can hold
        missing = [sig for sig in rec.columns if sig not in given]
        if missing:
            raise TrialError(f"--device fmu:{self.fmu}: trial.recording names {', '.join(missing)}, which the FMU "
                             "does not give")
        self.resolved, self.state_path = resolved, Path(root) / DEVICE_DIR / "stage.npz"

    def close(self) -> None:
        """The stage FMU closed (its state is in stage.npz after every trial)."""
        if self.plant is not None:
            self.plant.close()
            self.plant, self.running = None, False

    def dry(self, tables_: dict[str, Path], trial: int, method: str, cycles: int = 1) -> list[str]:
        """What play() would do."""
        return [f"play {', '.join(map(str, tables_.values()))} {cycles} time(s) on {self.fmu}, never reset"]

    def play(self, tables_: dict[str, Path], recording: Path, trial: int, method: str, cycles: int = 1) -> None:
        """The table(s) played `cycles` times back to back on the running stage (started, or continued from
        stage.npz), the recording written to `recording` (atomically: a kill leaves none, as a program's
        .partial file does)."""
        from ..fmi.component import FmuError
        from ..results import write_npz
        from .tables import um_per_unit
        spec, axes = self.resolved.trial, self.resolved.axes
        f = um_per_unit(spec)
        inputs = {s.reference: np.tile(np.loadtxt(tables_[a], ndmin=1) * f, cycles)
                  for a, s in zip(axes.names, axes.signals)}
        try:
            if not self.running and self.state_path.exists() and self.plant.can_serialize:
                with np.load(self.state_path, allow_pickle=False) as z:
                    self.plant.set_state(z["fmu_state"].tobytes(), int(z["steps"]))
                self.running = True
            out = self.plant.simulate(inputs, mode="continue" if self.running else "start")
            self.running = True
            if self.plant.can_serialize:
                data, steps = self.plant.get_state()
                write_npz(self.state_path, {"fmu_state": np.frombuffer(data, np.uint8), "steps": np.array(steps)})
        except FmuError as e:
            self.running = False
            raise TrialError(f"--device fmu:{self.fmu}: trial {trial}: {e}; nothing was learnt from it") from None
        n = len(next(iter(inputs.values())))
        ours = {"time": np.arange(n) * spec.sample_time, **{s.reference: inputs[s.reference] for s in axes.signals}}
        write_recording(recording, spec.recording, {**ours, **out})


def parse_device(spec: str, timeout: float = 3600.0):
    """The device of --device SPEC: command:PROGRAM ARG ..., fmu:FMU or pi-gcs:HOST[:PORT]."""
    kind, _, rest = spec.partition(":")
    if kind == "pi-gcs":
        from .pi_gcs import PiGcsDevice
        return PiGcsDevice.parse(spec)
    if kind == "fmu":
        if not rest.strip():
            raise TrialError(f"--device {spec!r}: expected fmu:FMU (bundled:NAME or a path)")
        return FmuDevice(rest.strip())
    return CommandDevice.parse(spec, timeout)


def run_trials(scenario_path, out, device, trials: int | None = None, method: str | None = None,
               suffix: str = ".csv", model=None, overrides=()) -> int:
    """`reflearn trial run`: start OUT from SCENARIO (or continue it: the same scenario), then play, record
    and learn trial after trial. Returns the exit status of the last `trial update` (0, or session.STOPPED)."""
    from . import session
    folder = TrialFolder(out)
    resolved = session.load_trial_scenario(scenario_path, overrides)
    if folder.exists():
        _check_same_scenario(folder, resolved, scenario_path)
        session._say(f"{folder.root}: continuing ({session._where_text(folder)})")
    else:
        session.start(scenario_path, out, model, overrides, then=False)
    meta = folder.meta()
    name = session._pick_method(meta, method, folder.root)
    (folder.root / DEVICE_DIR).mkdir(exist_ok=True)
    try:
        device.prepare(resolved, folder.root)
        return _trials(folder, resolved, name, device, trials, suffix)
    finally:
        device.close()


def _check_same_scenario(folder: TrialFolder, resolved, scenario_path) -> None:
    """TrialError unless the trial folder was started from this scenario (with the same --set)."""
    if folder.meta().get("scenario_sha256") != resolved.digest():
        raise TrialError(f"{folder.root}: started from another scenario than {scenario_path} (or other --set): "
                         "continue it with the scenario it was started from, or give a new --out")


def _trials(folder, resolved, name, device, trials, suffix) -> int:
    """run_trials' loop: play, record and learn until the method stops or `trials` were played."""
    from . import session
    from .tables import played_cycles
    played, status = 0, 0
    while trials is None or played < trials:
        state = folder.state(name)
        if state["status"] != "learning":
            session._say(f"{name}: {state['status']} after trial {state['trials_done']} ({state['message']})")
            break
        k = state["trials_done"] + 1
        recording = folder.root / DEVICE_DIR / f"{name}_trial_{k:03d}{suffix}"
        if recording.exists():
            session._say(f"{name} trial {k}: recorded before the last stop, learning from {recording}")
        else:
            device.play(session.trial_tables(folder, name, k, resolved.axes), recording, k, name,
                        played_cycles(resolved.trial))
        try:
            status = session.update(folder.root, recording, name)
        except (TrialError, RecordingError):     # refused: set aside, or every later `trial run` would retry it
            recording.replace(recording.with_name(recording.stem + ".refused" + recording.suffix))
            raise
        played += 1
    return status


def command(args) -> int:
    device = parse_device(args.device, args.device_timeout)
    if args.trials is not None and args.trials < 1:
        print("reflearn trial run: error: --trials must be at least 1", file=sys.stderr)
        return 2
    if not re.fullmatch(r"\.[A-Za-z0-9]{1,8}", args.recording_suffix):
        print(f"reflearn trial run: error: --recording-suffix {args.recording_suffix!r}: expected a file suffix "
              "such as .csv or .mat", file=sys.stderr)
        return 2
    if args.dry_run:
        return dry_run(args.scenario, args.out, device, args.method, args.model, args.set)
    return run_trials(args.scenario, args.out, device, args.trials, args.method, args.recording_suffix, args.model,
                      args.set)


def dry_run(scenario_path, out, device, method=None, model=None, overrides=()) -> int:
    """`trial run --dry-run`: the next trial's tables made as `trial run` would make them (in a temporary copy of
    OUT, or a temporary start of it), and what the device would be sent for them printed; OUT is left as it is."""
    import contextlib
    import io
    import shutil
    import tempfile
    from . import session
    from .tables import played_cycles
    resolved = session.load_trial_scenario(scenario_path, overrides)
    with tempfile.TemporaryDirectory(prefix="reflearn_dry_run_") as tmp:
        folder = TrialFolder(Path(tmp) / "trial")
        if TrialFolder(out).exists():
            _check_same_scenario(TrialFolder(out), resolved, scenario_path)
            shutil.copytree(out, folder.root, ignore=shutil.ignore_patterns(DEVICE_DIR))
        else:
            with contextlib.redirect_stdout(io.StringIO()):     # its "play ..." names the temporary copy
                session.start(scenario_path, folder.root, model, overrides, then=False)
        name = session._pick_method(folder.meta(), method, folder.root)
        k = folder.state(name)["trials_done"] + 1
        try:
            device.prepare(resolved, folder.root)
            lines = device.dry(session.trial_tables(folder, name, k, resolved.axes), k, name,
                               played_cycles(resolved.trial))
        finally:
            device.close()
    print(f"{name} trial {k}, dry run: nothing was sent that changes the stage, nothing was written to {out}")
    for line in lines:
        print(f"  {line}")
    return 0
