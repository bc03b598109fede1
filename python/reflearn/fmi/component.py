"""An FMU (FMI 2.0 or 3.0 co-simulation, any vendor's) as a component of the master.

The master speaks our signal names and units (x_r, x, u_ff, d in um and V); a
VariableMap translates them to the FMU's names and units. `simulate` steps the FMU at
a fixed communication step through whole input sequences, calling the FMI functions
through ctypes with preallocated buffers (the per-step cost is the FMI call itself).
"""
from __future__ import annotations

import ctypes
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from ..axes import SIGNAL_UNITS
from .archive import UnsafeArchive, check_archive, safe_extract
from .build import STEPPER_SOURCE, build_stepper

# factors to our units: value_ours = value_fmu * factor
UNIT_FACTORS = {
    "um": {"m": 1e6, "mm": 1e3, "um": 1.0, "µm": 1.0, "nm": 1e-3},
    "V": {"V": 1.0, "mV": 1e-3, "kV": 1e3},
}
INPUT_SIGNALS = ("x_r", "u_ff", "d")
OUTPUT_SIGNALS = ("x", "x_true", "u")


class FmuError(RuntimeError):
    """An FMU that cannot be used as asked: the message names the FMU and the variable."""


@dataclass
class Mapped:
    signal: str          # our name
    variable: str        # the FMU's name
    scale: float         # value_fmu = value_ours * scale
    vr: int
    causality: str


@dataclass
class VariableMap:
    """Our signal name -> FMU variable name and scale (value_fmu = value_ours * scale)."""
    names: dict = field(default_factory=dict)
    scales: dict = field(default_factory=dict)

    def variable(self, signal: str) -> str:
        return self.names.get(signal, signal)


def declared_unit(var) -> str | None:
    unit = getattr(var, "unit", None)
    if unit is None and getattr(var, "declaredType", None) is not None:
        unit = getattr(var.declaredType, "unit", None)
    return unit


def unit_scale(signal: str, unit: str | None, fmu_name: str, var_name: str) -> float:
    """Scale from our unit to the FMU's declared unit (value_fmu = value_ours * scale)."""
    ours = SIGNAL_UNITS.get(signal)
    if ours is None or unit is None:
        return 1.0
    factors = UNIT_FACTORS[ours]
    if unit not in factors:
        raise FmuError(f"{fmu_name}: variable {var_name!r} (mapped to {signal}) has unit {unit!r}, "
                       f"which cannot be converted to {ours}; give a scale in the variable map")
    return 1.0 / factors[unit]


def connect_signal(variables: dict, varmap: VariableMap, sig: str, causalities, fmu_name: str,
                   required: bool = True) -> Mapped | None:
    """Map one of our signals onto an FMU variable; FmuError names what is wrong."""
    name = varmap.variable(sig)
    var = variables.get(name)
    if var is None:
        if required:
            raise FmuError(f"{fmu_name}: no variable {name!r} for signal {sig} "
                           f"(map it: plant.map.{sig} = \"NAME\" in a scenario, --map {sig}=NAME on the command line)")
        return None
    if var.causality not in causalities:
        raise FmuError(f"{fmu_name}: variable {name!r} (signal {sig}) has causality "
                       f"{var.causality!r}, expected {' or '.join(causalities)}")
    if var.type not in ("Real", "Float64", "Float32"):
        raise FmuError(f"{fmu_name}: variable {name!r} (signal {sig}) is {var.type}, expected a real")
    scale = varmap.scales.get(sig)
    if scale is None:
        scale = unit_scale(sig, declared_unit(var), fmu_name, name)
    return Mapped(sig, name, float(scale), int(var.valueReference), var.causality)


def set_values(slave, variables: dict, values: dict, fmi_version: int = 2) -> None:
    """Set FMU variables by name through an fmpy slave, each with its declared type."""
    for name, value in values.items():
        var = variables[name]
        vr = [var.valueReference]
        if var.type in ("Integer", "Int32", "Int64", "Enumeration"):
            (slave.setInteger if fmi_version == 2 else slave.setInt32)(vr, [int(value)])
        elif var.type == "Boolean":
            slave.setBoolean(vr, [bool(value)])
        elif var.type == "String":
            slave.setString(vr, [str(value)])
        else:
            (slave.setReal if fmi_version == 2 else slave.setFloat64)(vr, [float(value)])


LOG_CAP = 1024 ** 2         # bytes of FMU log messages a process prints (a plant logged 18 MB in 3 short iterations)
_LOGGED = {"bytes": 0, "dropped": False}


def log_message(*args) -> None:
    """An FMU's log message (FMI 2 and 3 loggers alike: status, category and message last) on stderr, one
    line; bytes that are not UTF-8 are replaced, never a traceback from inside the callback. Past LOG_CAP bytes
    in this process the messages are dropped, and that is said once."""
    status, message = args[-3], args[-1]
    label = {0: "OK", 1: "WARNING", 2: "DISCARD", 3: "ERROR", 4: "FATAL", 5: "PENDING"}.get(status, str(status))
    text = message.decode("utf-8", "replace") if isinstance(message, bytes) else str(message)
    line = f"[{label}] {' '.join(text.split())}"
    _LOGGED["bytes"] += len(line) + 1
    if _LOGGED["bytes"] > LOG_CAP:
        if not _LOGGED["dropped"]:
            _LOGGED["dropped"] = True
            print(f"[reflearn] the FMUs of this process logged more than {LOG_CAP} bytes: their further log messages "
                  "are dropped", file=sys.stderr, flush=True)
        return
    print(line, file=sys.stderr, flush=True)


_CALLBACKS = []


def _fmi2_callbacks():
    """fmpy's FMI 2 callbacks with log_message as the logger (made once: the FMU keeps the pointer)."""
    if not _CALLBACKS:
        from fmpy.fmi2 import (calloc, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, free)
        from fmpy.logging import addLoggerProxy
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(log_message)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(ctypes.byref(cb))
        _CALLBACKS.append(cb)
    return _CALLBACKS[0]


def free_instance(slave) -> None:
    """fmi2FreeInstance / fmi3FreeInstance of an instance being discarded: an FMU failing in it changes nothing."""
    try:
        slave.freeInstance()
    except Exception:
        pass


_STEPPER = []


def _stepper():
    """The C stepper library, built on first use. One that cannot be built or loaded is an
    error (FmuError), never a silent fall back to the per-step Python loop (25x slower)."""
    if not _STEPPER:
        try:
            path = build_stepper(log=lambda *_: None)
            if path is None:
                raise FmuError("gcc not found")
            lib = ctypes.CDLL(str(path))
            for f in (lib.run_fmi2, lib.run_fmi3):
                f.restype = ctypes.c_int
                f.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p,
                              ctypes.c_size_t, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t,
                              ctypes.c_double, ctypes.c_size_t, ctypes.c_void_p, ctypes.c_void_p]
            _STEPPER.append(lib)
        except Exception as e:
            msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise FmuError(f"the C stepper ({STEPPER_SOURCE.name}) cannot be built or loaded: {msg}; "
                           "install gcc and run `reflearn build`") from None
    return _STEPPER[0]


class FmuInterface:
    """What a co-simulation FMU offers the master, read from its model description alone (no
    binary is loaded): the connected signals, parameters, step and declared input ranges.

    inputs/outputs: our signal names to connect. parameters: FMU variable name -> value.
    The roles.Plant protocol is this interface plus `simulate` and `close`.
    """

    def __init__(self, path: str | Path, varmap: VariableMap | None = None, parameters: dict | None = None,
                 inputs=INPUT_SIGNALS, outputs=OUTPUT_SIGNALS, required=("x_r", "x"), step: float | None = None):
        self.path = Path(path)
        if not self.path.exists():
            raise FmuError(f"FMU not found: {self.path}")
        self.varmap = varmap or VariableMap()
        try:
            check_archive(self.path)
            self.md = read_model_description(str(self.path), validate=False)
        except UnsafeArchive as e:
            raise FmuError(str(e)) from None
        except Exception as e:      # not a zip, no or a malformed modelDescription.xml
            raise FmuError(f"{self.path}: not a readable FMU ({e}); `reflearn validate` says more") from None
        if self.md.coSimulation is None:
            raise FmuError(f"{self.path.name}: the FMU does not support co-simulation")
        self.fmi_version = int(self.md.fmiVersion.split(".")[0])
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.inputs = self._connect(inputs, required, ("input",))
        self.outputs = self._connect(outputs, required, ("output",))
        self.parameters = dict(parameters or {})
        for name in self.parameters:
            if name not in self.variables:
                raise FmuError(f"{self.path.name}: no variable {name!r} to set as a parameter "
                               f"(parameters: {', '.join(self.parameter_names())})")
            var = self.variables[name]
            if var.causality not in ("parameter", "input"):
                raise FmuError(f"{self.path.name}: {name!r} has causality {var.causality}, not parameter")
            value = self.parameters[name]
            for bound, ok in ((var.min, lambda b: value >= float(b)), (var.max, lambda b: value <= float(b))):
                if bound is not None and not ok(bound):
                    raise FmuError(f"{self.path.name}: parameter {name} = {value!r} is outside its declared "
                                   f"range [{var.min}, {var.max}]")
        default_step = self.md.defaultExperiment.stepSize if self.md.defaultExperiment else None
        self.step = float(step or default_step or 0)
        if not self.step:
            raise FmuError(f"{self.path.name}: no step size: the FMU has no DefaultExperiment stepSize, give plant.step")

    def parameter_names(self) -> list[str]:
        return [v.name for v in self.md.modelVariables if v.causality == "parameter"]

    @property
    def can_serialize(self) -> bool:
        """Whether the FMU declares that its state can be got, set and serialized (a checkpoint can hold it)."""
        cs = self.md.coSimulation
        return bool(cs.canGetAndSetFMUstate and cs.canSerializeFMUstate)

    def _connect(self, signals, required, causalities) -> dict[str, Mapped]:
        out = {}
        for sig in signals:
            m = connect_signal(self.variables, self.varmap, sig, causalities, self.path.name, sig in required)
            if m is not None:
                out[sig] = m
        return out

    def range_violation(self, inputs: dict[str, np.ndarray]) -> str | None:
        """Where an input leaves its variable's declared [min, max], in words; None if nowhere."""
        for sig, arr in inputs.items():
            m = self.inputs.get(sig)
            var = self.variables.get(m.variable) if m else None
            if var is None:
                continue
            lo = float(var.min) if var.min is not None else -np.inf
            hi = float(var.max) if var.max is not None else np.inf
            vals = np.asarray(arr, float) * m.scale
            bad = np.nonzero((vals < lo) | (vals > hi) | ~np.isfinite(vals))[0]
            if len(bad):
                k = int(bad[0])
                if not np.isfinite(vals[k]):
                    return f"{sig} = {arr[k]:.6g} at t = {k * self.step:.6g} s is not a finite number (NaN or Inf)"
                return (f"{sig} = {arr[k]:.6g} at t = {k * self.step:.6g} s is outside {m.variable}'s declared "
                        f"range [{lo:g}, {hi:g}] (FMU units)")
        return None


class FmuComponent(FmuInterface):
    """A co-simulation FMU stepped by the master in this process (roles.Plant); the inner loop
    is C (fmi/c/stepper.c) unless per_step."""

    def __init__(self, path: str | Path, varmap: VariableMap | None = None, parameters: dict | None = None,
                 inputs=INPUT_SIGNALS, outputs=OUTPUT_SIGNALS, required=("x_r", "x"), step: float | None = None,
                 instance_name: str = "plant", per_step: bool = False, unzipdir: str | Path | None = None):
        super().__init__(path, varmap, parameters, inputs, outputs, required, step)
        self._unzipdir = safe_extract(self.path, unzipdir)
        self.instance_name = instance_name
        self._slave = None
        self._needs_reset = False
        self.elapsed: int | None = None     # steps since initialisation of a running stream (simulate "start")
        self.per_step = per_step      # True: the Python loop instead of the C stepper
        self.progress = ctypes.c_size_t(0)   # steps done in the current run (shared memory when isolated)

    # ---- lifecycle ----
    def _new_slave(self):
        cls = FMU2Slave if self.fmi_version == 2 else FMU3Slave
        slave = cls(guid=self.md.guid, unzipDirectory=str(self._unzipdir),
                    modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=self.instance_name)
        if self.fmi_version == 2:
            slave.instantiate(callbacks=_fmi2_callbacks())
        else:
            slave.instantiate(logMessage=log_message)
        return slave

    def _set_parameters(self, slave, overrides: dict | None = None) -> None:
        set_values(slave, self.variables, {**self.parameters, **(overrides or {})}, self.fmi_version)

    def _start(self, overrides: dict | None = None):
        if self._slave is None:
            self._slave = self._new_slave()
        elif self._needs_reset:
            try:
                self._slave.reset()
            except Exception:   # reset not supported or failed: a fresh instance
                self._discard()
                self._slave = self._new_slave()
        s = self._slave
        self._needs_reset = True
        if self.fmi_version == 2:
            s.setupExperiment(startTime=0.0)
        self._set_parameters(s, overrides)
        if self.fmi_version == 2:
            s.enterInitializationMode()
        else:
            s.enterInitializationMode(startTime=0.0)
        s.exitInitializationMode()
        return s

    def _discard(self):
        self.elapsed = None
        if self._slave is not None:
            free_instance(self._slave)
            self._slave = None

    def close(self):
        self._discard()
        shutil.rmtree(self._unzipdir, ignore_errors=True)

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    # ---- stepping ----
    def simulate(self, inputs: dict[str, np.ndarray], n: int | None = None,
                 overrides: dict | None = None, mode: str = "reset") -> dict[str, np.ndarray]:
        """Step through whole input sequences (our names and units); one sample per step.

        `overrides`: parameter values for this run only (e.g. a fresh noise seed).

        Output sample k is the FMU's output at t_k = k * step. mode:
        - "reset": reset (or a new instance), n - 1 steps: sample 0 after initialisation, sample k
          after the step from t_{k-1} that used input sample k-1 (the last input is never applied);
        - "start": the same, then one step more: the FMU is left at t_n, input n-1 applied, for a
          following "continue";
        - "continue": no reset (the stage's state carries over), n steps on from where the last
          "start" or "continue" left it: sample 0 is the output there.
        """
        if mode not in ("reset", "start", "continue"):
            raise ValueError(f"mode {mode!r}: expected reset, start or continue")
        if mode == "continue" and self.elapsed is None:
            raise FmuError(f"{self.path.name}: nothing to continue: no run was started (mode 'start') or the last failed")
        if mode == "continue" and overrides:
            raise FmuError(f"{self.path.name}: parameters cannot be changed in a continued run")
        if n is None:
            n = len(next(iter(inputs.values())))
        ins, u = self._input_rows(inputs, n)
        outs = list(self.outputs.values())
        steps = n - 1 if mode == "reset" else n
        y = np.empty((steps + 1, len(outs)))
        for name in overrides or {}:
            if name not in self.variables:
                raise FmuError(f"{self.path.name}: no parameter {name!r}")
        self.progress.value = 0
        k0 = self.elapsed if mode == "continue" else 0
        if mode != "continue":
            try:
                slave = self._start(overrides)
            except FmuError:
                raise
            except Exception as e:      # an FMI call failed while setting up: the FMU's log says why
                self._discard()
                raise FmuError(f"{self.path.name}: instantiation or initialisation failed ({e})") from None
        else:
            slave = self._slave
        self.elapsed = None
        try:
            self._loop(slave, ins, outs, u, y, k0)
        except FmuError:
            self._discard()
            raise
        if mode != "reset":
            self.elapsed = k0 + steps
        y = y[:n]
        for j, m in enumerate(outs):
            y[:, j] /= m.scale
        return {m.signal: y[:, j].copy() for j, m in enumerate(outs)}

    def get_state(self) -> tuple[bytes, int]:
        """The running stream's FMU state, serialized, and its steps since initialisation (simulate "start")."""
        if self.elapsed is None:
            raise FmuError(f"{self.path.name}: no running stream to take the state of")
        try:
            st = self._slave.getFMUState()
            data = bytes(self._slave.serializeFMUState(st))
            self._slave.freeFMUState(st)
        except Exception as e:
            raise FmuError(f"{self.path.name}: getting or serializing the FMU state failed ({e})") from None
        return data, self.elapsed

    def set_state(self, data: bytes, elapsed: int, overrides: dict | None = None) -> None:
        """A stream continued from get_state's (data, elapsed): the instance initialised (with `overrides`, as
        the stream's start was), then the state set into it; the next simulate is a "continue"."""
        try:
            slave = self._start(overrides)
            des = slave.deSerializeFMUstate if self.fmi_version == 2 else slave.deserializeFMUState
            st = des(data)
            slave.setFMUState(st)
            slave.freeFMUState(st)
        except Exception as e:
            self._discard()
            raise FmuError(f"{self.path.name}: setting the FMU state failed ({e})") from None
        self.elapsed = int(elapsed)

    def _input_rows(self, inputs: dict[str, np.ndarray], n: int) -> tuple[list[Mapped], np.ndarray]:
        """The connected inputs and their (n, inputs) samples in the FMU's units."""
        unknown = set(inputs) - set(self.inputs)
        if unknown:
            raise FmuError(f"{self.path.name}: no input for signal(s) {', '.join(sorted(unknown))}")
        ins = [self.inputs[s] for s in inputs]
        u = np.empty((n, len(ins)))
        for j, m in enumerate(ins):
            arr = np.asarray(inputs[m.signal], dtype=float)
            if arr.shape != (n,):
                raise FmuError(f"input {m.signal} has shape {arr.shape}, expected ({n},)")
            u[:, j] = arr * m.scale
        return ins, u

    def _loop(self, slave, ins, outs, u, y, k0: int = 0):
        """len(y) - 1 steps from t = k0 * step (stepper.c's contract)."""
        stepper = None if self.per_step else _stepper()
        if stepper is None:
            self._loop_python(slave, ins, outs, u, y, k0)
        else:
            self._loop_c(stepper, slave, ins, outs, u, y, k0)
        if not np.all(np.isfinite(y)):
            bad = int(np.argmax(~np.all(np.isfinite(y), axis=1)))
            raise FmuError(f"{self.path.name}: output is NaN or Inf at t = {bad * self.step:.6g} s (sample {bad})")

    def _loop_c(self, stepper, slave, ins, outs, u, y, k0):
        """The whole sequence in one call into reflearn/c/stepper.c."""
        n = len(y)
        names = ("fmi2SetReal", "fmi2DoStep", "fmi2GetReal") if self.fmi_version == 2 else \
            ("fmi3SetFloat64", "fmi3DoStep", "fmi3GetFloat64")
        fns = [ctypes.cast(getattr(slave.dll, f), ctypes.c_void_p) for f in names]
        run = stepper.run_fmi2 if self.fmi_version == 2 else stepper.run_fmi3
        vr_in = (ctypes.c_uint32 * max(len(ins), 1))(*[m.vr for m in ins])
        vr_out = (ctypes.c_uint32 * len(outs))(*[m.vr for m in outs])
        ubuf = np.ascontiguousarray(u, dtype=np.float64)
        ybuf = np.zeros((n, len(outs)))
        failed = ctypes.c_size_t(0)
        status = run(*fns, ctypes.c_void_p(slave.component), vr_in, len(ins), vr_out, len(outs),
                     ubuf.ctypes.data, ybuf.ctypes.data, n - 1, float(self.step), k0, ctypes.byref(failed),
                     ctypes.byref(self.progress))
        if status > 1:
            raise FmuError(self._where("stepping (status %d)" % status, (k0 + failed.value) * self.step))
        y[:] = ybuf

    def _loop_python(self, slave, ins, outs, u, y, k0):
        """Per-step path: the same loop through ctypes from Python (no compiler needed)."""
        n = len(y)
        h = float(self.step)
        if self.fmi_version == 2:
            dll, comp = slave.dll, slave.component
            set_real, do_step, get_real = dll.fmi2SetReal, dll.fmi2DoStep, dll.fmi2GetReal
            set_real.argtypes = get_real.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p]
            do_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
            step = lambda t: do_step(comp, t, h, 1)
            setv = lambda vr, nv, buf: set_real(comp, vr, nv, buf)
            getv = lambda vr, nv, buf: get_real(comp, vr, nv, buf)
        else:
            dll, comp = slave.dll, slave.component
            set_f, do_step, get_f = dll.fmi3SetFloat64, dll.fmi3DoStep, dll.fmi3GetFloat64
            set_f.argtypes = get_f.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p, ctypes.c_size_t]
            do_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_bool,
                                ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
            flags = (ctypes.c_bool * 3)()
            last = ctypes.c_double()
            p0, p1, p2, pl = (ctypes.addressof(flags), ctypes.addressof(flags) + 1,
                              ctypes.addressof(flags) + 2, ctypes.addressof(last))
            step = lambda t: do_step(comp, t, h, True, p0, p1, p2, pl)
            setv = lambda vr, nv, buf: set_f(comp, vr, nv, buf, nv)
            getv = lambda vr, nv, buf: get_f(comp, vr, nv, buf, nv)
        n_in, n_out = len(ins), len(outs)
        vr_in = (ctypes.c_uint32 * n_in)(*[m.vr for m in ins])
        vr_out = (ctypes.c_uint32 * n_out)(*[m.vr for m in outs])
        ubuf = np.ascontiguousarray(u)
        ybuf = np.zeros(n_out)
        yaddr = ybuf.ctypes.data
        row = ubuf.strides[0]
        uaddr = ubuf.ctypes.data
        if n_in and setv(vr_in, n_in, uaddr) > 1:
            raise FmuError(self._where("setting inputs", k0 * h))
        if getv(vr_out, n_out, yaddr) > 1:
            raise FmuError(self._where("reading outputs after initialisation", k0 * h))
        y[0] = ybuf
        for k in range(n - 1):
            t = (k0 + k) * h
            if n_in and setv(vr_in, n_in, uaddr + k * row) > 1:
                raise FmuError(self._where("setting inputs", t))
            if step(t) > 1:
                raise FmuError(self._where("doStep", t))
            if getv(vr_out, n_out, yaddr) > 1:
                raise FmuError(self._where("reading outputs", t + h))
            y[k + 1] = ybuf
            self.progress.value = k + 1

    def _where(self, what: str, t: float) -> str:
        return f"{self.path.name}: {what} failed at t = {t:.6g} s (see the FMU's log above)"
