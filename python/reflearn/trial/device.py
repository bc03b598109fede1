"""Trials played by the stage's controller itself (issue 29, the `command:` device): `reflearn trial run`
starts a trial folder (or continues one), then per trial has the device play the trial's table(s) with its
recorder armed and hand back the recording, and learns from it (`trial update`), until the method converges
or stops, or --trials trials were played.

A device is given as SPEC:

    command:PROGRAM ARG ...    a program of the user's, run once per trial (no shell: the words are split as a
                               shell would, then each placeholder is filled): {table} (one axis; {table_x},
                               {table_y} for a scan), {recording} (where it must write the recording), {trial}
                               (the trial's number, 1, 2, ...), {method}. scripts/simulated_stage.py is one:
                               command:python scripts/simulated_stage.py {table} {recording} --seed {trial}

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
from dataclasses import dataclass
from pathlib import Path

from .recording import RecordingError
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
            raise TrialError(f"--device {spec!r}: expected command:PROGRAM ARG ... (the only device kind so far)")
        try:
            words = tuple(shlex.split(rest))
        except ValueError as e:
            raise TrialError(f"--device {spec!r}: {e}") from None
        if not any("{recording}" in w for w in words):
            raise TrialError(f"--device {spec!r}: no {{recording}}: where would the program write the recording?")
        return cls(words, timeout)

    def argv(self, tables_: dict[str, Path], recording: Path, trial: int, method: str) -> list[str]:
        """The program's words with the placeholders filled ({table} for one axis, {table_x}, {table_y})."""
        fill = {"recording": str(recording), "trial": str(trial), "method": method,
                **{f"table_{a}": str(p) for a, p in tables_.items()}}
        if len(tables_) == 1:
            fill["table"] = str(next(iter(tables_.values())))
        try:
            return [w.format(**fill) for w in self.words]
        except (KeyError, IndexError, ValueError) as e:
            raise TrialError(f"--device: placeholder {e} is not one of {', '.join('{' + k + '}' for k in fill)}") \
                from None

    def play(self, tables_: dict[str, Path], recording: Path, trial: int, method: str) -> None:
        """Run the program for one trial; the recording is at `recording` afterwards (TrialError otherwise)."""
        partial = recording.with_name(recording.stem + ".partial" + recording.suffix)
        partial.unlink(missing_ok=True)
        argv = self.argv(tables_, partial, trial, method)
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


def run_trials(scenario_path, out, device: CommandDevice, trials: int | None = None, method: str | None = None,
               suffix: str = ".csv", model=None, overrides=()) -> int:
    """`reflearn trial run`: start OUT from SCENARIO (or continue it: the same scenario), then play, record
    and learn trial after trial. Returns the exit status of the last `trial update` (0, or session.STOPPED)."""
    from . import session
    folder = TrialFolder(out)
    resolved = session.load_trial_scenario(scenario_path, overrides)
    if folder.exists():
        if folder.meta().get("scenario_sha256") != resolved.digest():
            raise TrialError(f"{folder.root}: started from another scenario than {scenario_path} (or other --set): "
                             "continue it with the scenario it was started from, or give a new --out")
        session._say(f"{folder.root}: continuing ({session._where_text(folder)})")
    else:
        session.start(scenario_path, out, model, overrides, then=False)
    meta = folder.meta()
    name = session._pick_method(meta, method, folder.root)
    (folder.root / DEVICE_DIR).mkdir(exist_ok=True)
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
            device.play(session.trial_tables(folder, name, k, resolved.axes), recording, k, name)
        try:
            status = session.update(folder.root, recording, name)
        except (TrialError, RecordingError):     # refused: set aside, or every later `trial run` would retry it
            recording.replace(recording.with_name(recording.stem + ".refused" + recording.suffix))
            raise
        played += 1
    return status


def command(args) -> int:
    device = CommandDevice.parse(args.device, args.device_timeout)
    if args.trials is not None and args.trials < 1:
        print("reflearn trial run: error: --trials must be at least 1", file=sys.stderr)
        return 2
    if not re.fullmatch(r"\.[A-Za-z0-9]{1,8}", args.recording_suffix):
        print(f"reflearn trial run: error: --recording-suffix {args.recording_suffix!r}: expected a file suffix "
              "such as .csv or .mat", file=sys.stderr)
        return 2
    return run_trials(args.scenario, args.out, device, args.trials, args.method, args.recording_suffix, args.model,
                      args.set)
