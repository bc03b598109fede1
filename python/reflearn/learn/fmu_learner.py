"""The C learner FMU (fmus/ReferenceLearner) behind the learner interface of our master.

`FmuLearner` has the interface of RbfnnLearner / IlcLearner (start, update, state,
set_state) and does the learning in the FMU, so the master can run the same C code a
Simulink or libcosim host runs, and a test can hold the two against each other.

How the FMU is fed (table mode, gap = 0):
- `start(t, x_d, first)` writes x_d and x_init = first.x_r as resources/x_d.csv and
  resources/x_init.csv into a private copy of the FMU (values in um, scale = 1), so the
  FMU knows the whole task at initialisation, as RbfnnLearner.start does.
- The FMU reveals a repetition's reference sample by sample while it is stepped with that
  repetition's measurements. The master needs the whole x_r before the plant runs, so the
  adapter previews it: get the FMU state, step through the repetition with x = x_d (x_r
  does not depend on x within a repetition: no feedthrough), read x_r, set the state back.
- `update(record)` steps the FMU through the repetition with the measured record.x (the
  step from t_k records x[k]); the step recording the last sample performs the update
  (gap = 0), and the preview then gives the next repetition's reference.
The FMU's own guard stops learning: `update` then raises LearningStopped (as the Python
learners do) and the FMU keeps playing its best reference.

A learner FMU is someone else's code, as a plant is: the master runs it as `IsolatedLearner`, an FmuLearner in
a child process (fmi.isolation.Child: memory limit, watchdog), so that a crash, exit() or hang in it fails that
method (LearnerFailed, the best reference kept, the report written) instead of ending the master.
"""
from __future__ import annotations

import ctypes
import shutil
from pathlib import Path

import numpy as np
from fmpy import read_model_description

from ..fmi.archive import UnsafeArchive, check_archive, owned_tempdir, safe_extract
from ..fmi.component import FmuError, free_instance, set_values
from ..fmi.isolation import ITERATION_TIMEOUT, MEMORY_LIMIT, STEP_TIMEOUT, Child
from ..roles import Command, IterationRecord, LearnerFailed, LearningStopped
from .rbfnn import gain_only_changes, gain_only_message

METHODS = {"rbfnn": 0, "ilc_x_r": 1, "ilc_reference": 1, "ilc_u_ff": 2, "ilc_uff": 2}


def table_bytes(t: np.ndarray, values: np.ndarray, name: str) -> bytes:
    """A learner table (fmus/ReferenceLearner/README.md): `time,NAME`, one row per sample, full float64 precision."""
    rows = [f"time,{name}"] + [f"{float(a)!r},{float(b)!r}" for a, b in zip(t, values)]
    return ("\n".join(rows) + "\n").encode()


def write_table(path: Path, t: np.ndarray, values: np.ndarray, name: str) -> None:
    Path(path).write_bytes(table_bytes(t, values, name))


_LOGGER6 = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                            ctypes.c_void_p)


def fmi2_callbacks(sink):
    """FMI 2 callbacks whose logger hands each message (str) to `sink`.

    Our FMUs call logger(env, instance, status, category, "%s", message); ctypes cannot
    take C varargs, but on x86-64 (System V and Windows) the first variadic pointer is
    passed like a sixth argument, so the logger reads it as one, and only when the format
    is exactly "%s" (other formats are passed on unformatted). fmpy's addLoggerProxy is
    not used: it keeps one process-wide logger, which would reroute every other FMI 2
    FMU's messages here and call a freed callback once this one is gone."""
    from fmpy import fmi2

    def log(env, instance, status, category, fmt, arg):
        if fmt == b"%s" and arg:
            sink(ctypes.string_at(arg).decode(errors="replace"))
        else:
            sink((fmt or b"").decode(errors="replace"))

    keep = _LOGGER6(log)
    cb = fmi2.fmi2CallbackFunctions()
    cb.logger = ctypes.cast(keep, fmi2.fmi2CallbackLoggerTYPE)
    cb.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmi2.calloc)
    cb.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmi2.free)
    cb._keep = keep          # the callback lives as long as the struct
    return cb


def _outside_declared_range(variable, value) -> str | None:
    """Why `value` cannot be set to a numeric FMU variable (not finite, not a whole number for an integer,
    outside its declared min..max), or None; checked before the FMU is instantiated."""
    if variable is None or variable.type not in ("Real", "Float64", "Integer", "Int32"):
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        return "is not a finite number"
    if variable.type in ("Integer", "Int32") and value != int(value):
        return "is not a whole number"
    lo, hi = (float(b) if b not in (None, "") else None for b in (variable.min, variable.max))
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        return f"is outside its declared range [{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]"
    return None


class FmuLearner:
    """Drive the ReferenceLearner FMU (FMI 2 or 3) one repetition per `update`.

    path: the learner FMU. sample_time: Ts [s]. method: "rbfnn", "ilc_x_r", "ilc_u_ff"
    (or 0, 1, 2). params: further FMU parameters by their FMU names (alpha, gain, cutoff, q_cutoff;
    K, Q, nodes, spacing, width: away from their defaults with Q only, as RbfnnLearner; ilc_gain, ilc_lead,
    ilc_q_cutoff, patience, ...).
    """

    def __init__(self, path, sample_time: float, method="rbfnn", **params):
        self.path = Path(path)
        self.sample_time = float(sample_time)
        self.method = METHODS[method] if isinstance(method, str) else int(method)
        self.params = dict(params)
        try:                           # a learner FMU is someone else's zip, as a plant is: checked before it is read
            check_archive(self.path)
            self.md = read_model_description(str(self.path), validate=False)
        except UnsafeArchive:
            raise
        except Exception as e:         # not a zip, no or a malformed modelDescription.xml
            raise ValueError(f"{self.path}: not a readable FMU ({e})") from None
        self.fmi_version = int(self.md.fmiVersion.split(".")[0])
        self.variables = {v.name: v for v in self.md.modelVariables}
        for name in self.params:
            if name not in self.variables or self.variables[name].causality != "parameter":
                raise ValueError(f"{self.path.name}: no parameter {name!r}")
        for name, value in {"Ts": self.sample_time, "method": self.method, **self.params}.items():
            if why := _outside_declared_range(self.variables.get(name), value):
                raise ValueError(f"{self.path.name}: learner_options.{name} = {value!r} {why}")
        changed = gain_only_changes(self.params)
        if self.method == 0 and changed and not self.params.get("Q"):     # as RbfnnLearner (and the FMU) refuse them
            raise ValueError(gain_only_message(changed))
        self.vr = {n: self.variables[n].valueReference for n in
                   ("x", "x_d", "x_r", "u_ff", "repetition", "e_rms_last", "stopped", "best_repetition")}
        self.log: list[str] = []
        self.progress = None      # a ctypes counter of the samples stepped in a call, where a watchdog reads it
        self._slave = None
        self._dir = None

    # ---- FMU plumbing ----
    def _logger(self, *args):
        # FMI 3: env, status, category, message
        msg = args[-1]
        self.log.append(msg.decode(errors="replace") if isinstance(msg, bytes) else str(msg))

    def _instantiate(self):
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave
        cls = FMU2Slave if self.fmi_version == 2 else FMU3Slave
        self._slave = cls(guid=self.md.guid, unzipDirectory=str(self._dir),
                          modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="learner")
        if self.fmi_version == 2:
            self._callbacks = fmi2_callbacks(self.log.append)
            self._slave.instantiate(callbacks=self._callbacks)
        else:
            self._slave.instantiate(logMessage=self._logger)

    def _call(self, fn, *args, what=""):
        try:
            return fn(*args)
        except Exception as e:
            raise RuntimeError(f"{self.path.name}: {what or fn.__name__} failed: "
                               + ("; ".join(self.log[-3:]) or str(e))) from None

    def _set_real(self, name, value):
        f = self._slave.setReal if self.fmi_version == 2 else self._slave.setFloat64
        f([self.vr[name]], [float(value)])

    def _get_real(self, name):
        f = self._slave.getReal if self.fmi_version == 2 else self._slave.getFloat64
        return f([self.vr[name]])[0]

    def _get_int(self, name):
        f = self._slave.getInteger if self.fmi_version == 2 else self._slave.getInt32
        return int(f([self.vr[name]])[0])

    def _step(self):
        self._call(self._slave.doStep, self._t, self.sample_time, what=f"doStep at t = {self._t:.6g} s")
        self._k += 1
        self._t = self._k * self.sample_time
        self._tick()

    def _tick(self):
        """Progress for a watchdog (a sample stepped, or a stage of opening the FMU done)."""
        if self.progress is not None:
            self.progress.value += 1

    def _preview(self) -> Command:
        """The coming repetition's x_r (and u_ff), without changing the FMU's state."""
        n = len(self.x_d)
        state = self._slave.getFMUState()
        x_r, u_ff = np.empty(n), np.empty(n)
        k0 = self._k
        for k in range(n):
            x_r[k], u_ff[k] = self._get_real("x_r"), self._get_real("u_ff")
            if k < n - 1:
                self._set_real("x", self.x_d[k])
                self._step()
        self._slave.setFMUState(state)
        self._slave.freeFMUState(state)
        self._k = k0
        self._t = k0 * self.sample_time
        return Command(x_r, u_ff if self.method == 2 else self.u_ff)

    # ---- the learner interface ----
    def start(self, t, x_d, first: Command) -> Command:
        if self.method == 2 and first.u_ff is not None and np.any(np.asarray(first.u_ff) != 0):
            raise ValueError("the learner FMU's u_ff form starts from u_ff = 0")
        self._open(np.asarray(x_d, float), np.asarray(first.x_r, float), first.u_ff)
        self.command = self._preview()
        return self.command

    def _open(self, x_d: np.ndarray, x_init: np.ndarray, u_ff) -> None:
        """A private copy of the FMU with the task's tables, instantiated and initialised."""
        self.close()
        self.x_d, self.x_init, self.u_ff = x_d, x_init, u_ff
        self._dir = safe_extract(self.path, owned_tempdir("reflearn_learner_"))    # archive checks first
        self._tick()
        res = self._dir / "resources"
        res.mkdir(exist_ok=True)
        tt = np.arange(len(self.x_d)) * self.sample_time
        write_table(res / "x_d.csv", tt, self.x_d, "x_d")
        write_table(res / "x_init.csv", tt, x_init, "x_init")
        self._instantiate()
        self._tick()
        s = self._slave
        if self.fmi_version == 2:
            s.setupExperiment(startTime=0.0)
        values = {"Ts": self.sample_time, "period": len(self.x_d), "gap": 0, "method": self.method, **self.params}
        try:        # the FMU refuses a value: the method fails before it ran (master: "learner failed")
            self._call(set_values, s, self.variables, values, self.fmi_version, what="setting parameters")
        except RuntimeError as e:
            raise LearningStopped(str(e)) from None
        if self.fmi_version == 2:
            self._call(s.enterInitializationMode, what="enterInitializationMode")
        else:
            self._call(lambda: s.enterInitializationMode(startTime=0.0), what="enterInitializationMode")
        self._call(s.exitInitializationMode, what="exitInitializationMode")
        self._k, self._t = 0, 0.0

    def update(self, record: IterationRecord) -> Command:
        x = np.asarray(record.x, float)
        if x.shape != self.x_d.shape:
            raise ValueError(f"record.x has shape {x.shape}, expected {self.x_d.shape}")
        for k in range(len(x)):
            self._set_real("x", x[k])
            self._step()
        self.command = self._preview()
        if self._get_int("stopped"):
            msg = next((m for m in reversed(self.log) if "learning stopped" in m), "the learner FMU stopped learning")
            raise LearningStopped(msg)
        return self.command

    @property
    def repetition(self) -> int:
        return self._get_int("repetition")

    @property
    def e_rms_last(self) -> float:
        return self._get_real("e_rms_last")

    def state(self) -> dict:
        st = self._slave.getFMUState()
        data = self._slave.serializeFMUState(st)
        self._slave.freeFMUState(st)
        out = {"fmu_state": np.frombuffer(data, dtype=np.uint8).copy(), "k": self._k, "x_d": self.x_d,
               "x_init": self.x_init}
        if self.u_ff is not None:
            out["u_ff"] = np.asarray(self.u_ff, float)
        return out

    def set_state(self, state: dict) -> None:
        """Back to a state() (a checkpoint): a fresh instance is opened when there is none."""
        if self._slave is None:
            self._open(np.asarray(state["x_d"], float), np.asarray(state["x_init"], float), state.get("u_ff"))
        data = bytes(np.asarray(state["fmu_state"], np.uint8))
        des = self._slave.deSerializeFMUstate if self.fmi_version == 2 else self._slave.deserializeFMUState
        st = self._call(des, data, what="deserializing the FMU state")
        self._call(self._slave.setFMUState, st, what="setFMUState")
        self._slave.freeFMUState(st)
        self._k = int(state["k"])
        self._t = self._k * self.sample_time
        self.command = self._preview()

    def terminate(self) -> None:
        """fmiTerminate: the FMU writes its state_file, if one is set."""
        self._call(self._slave.terminate, what="terminate")

    def close(self) -> None:
        if self._slave is not None:
            free_instance(self._slave)
            self._slave = None
        if self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)
            self._dir = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


class IsolatedLearner:
    """FmuLearner's interface with the FMU in a child process. The description is checked here (FmuLearner's
    constructor runs no native code); the binary is loaded and stepped only in the child. A crash, exit(), hang
    (`limits`: no sample stepped for step_timeout s, a call over iteration_timeout s; [plant]'s, as for a
    generator FMU)
    or an error the FMU returns is a LearnerFailed naming it; LearningStopped (its guard) and ValueError (a task
    it cannot take) come through."""

    def __init__(self, path, sample_time: float, method="rbfnn", limits: dict | None = None, **params):
        checked = FmuLearner(path, sample_time, method, **params)
        self.path, self.params = checked.path, checked.params
        limits = {"step_timeout": STEP_TIMEOUT, "iteration_timeout": ITERATION_TIMEOUT, "memory_limit": MEMORY_LIMIT,
                  **(limits or {})}
        self._child = Child(FmuLearner, dict(path=path, sample_time=sample_time, method=method, **params),
                            self.path.name, "learner", checked.sample_time, limits["memory_limit"],
                            limits["step_timeout"], limits["iteration_timeout"], "plant.iteration_timeout",
                            passed=(LearningStopped, ValueError))
        self._k = 0           # samples the learner has stepped, for the time a message names

    def _call(self, verb: str, *args):
        try:
            if not self._child.alive:
                if verb not in ("start", "set_state"):
                    raise LearnerFailed(f"{self.path.name}: the learner process is gone (it failed before)")
                self._child.spawn()
            return self._child.call(verb, args, self._k)
        except FmuError as e:          # it could not start, or crashed, hung or returned an error
            raise LearnerFailed(str(e)) from None

    def start(self, t, x_d, first: Command) -> Command:
        self.command = self._call("start", t, x_d, first)
        return self.command

    def update(self, record: IterationRecord) -> Command:
        self.command = self._call("update", record)
        self._k += len(record.x)
        return self.command

    @property
    def repetition(self) -> int:
        return self._call("repetition")

    @property
    def e_rms_last(self) -> float:
        return self._call("e_rms_last")

    def state(self) -> dict:
        return self._call("state")

    def set_state(self, state: dict) -> None:
        self._call("set_state", state)
        self._k = int(state["k"])
        self.command = self._call("command")

    def terminate(self) -> None:
        self._call("terminate")

    def close(self) -> None:
        self._child.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
