"""A plant FMU in a child process: a crash, exit() or hang in its native code ends that
iteration with a clear error, not the master.

IsolatedFmu has FmuComponent's interface. The parent reads the model description (no
native code is loaded there); a spawned child loads the binary and runs each `simulate`.
The child writes the number of steps done to shared memory after every step, so the
parent can name the last good time when the child dies, and can tell a hang (no progress
for `step_timeout` seconds, or an iteration over `iteration_timeout`) from a slow run.
A dead child is replaced by a fresh one at the next call.

Every child that loads an untrusted FMU (this one for the plant and a generator FMU, learn.fmu_learner's
IsolatedLearner for a learner FMU, and the `reflearn validate` probe) starts through `limit_child`: an
address-space limit (RLIMIT_AS, so an FMU that allocates without bound fails in its own process) and a
parent-death signal (a killed master takes its children with it). For a plant or generator the parent
creates the extraction folder (`extraction_dir`) and removes it whatever the child did; a learner's child
extracts its own, named after the child, and removes it when told to stop; `Child.kill` sweeps it where the child
did not exit by itself. Folders left by a
master that was itself killed are removed by the next one (`fmi.archive.sweep_stale`, which sweeps every
temporary folder the package names after a process that no longer runs).
"""
from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import resource
import shutil
import signal
import time
from pathlib import Path

from .archive import owned_tempdir, sweep_stale
from .component import FmuComponent, FmuError, FmuInterface

STARTUP_TIMEOUT = 120.0    # s for the child to import Python and open the FMU
# a child's limits where no scenario gives them: [plant]'s defaults (scenario.PlantSpec, a layer above this
# one, cannot be imported here; tests/test_safe_loading.py checks that the two agree)
MEMORY_LIMIT = 4 * 1024 ** 3     # bytes of address space for a child (plant.memory_limit)
STEP_TIMEOUT = 10.0              # s without progress before a child counts as hung (plant.step_timeout)
ITERATION_TIMEOUT = 600.0        # s one call may take (plant.iteration_timeout)
PR_SET_PDEATHSIG = 1
PREFIX = "reflearn_child_"      # <parent pid>_<random>: distinct from safe_extract's own reflearn_fmu_ folders


def limit_child(memory_limit: int, parent: int) -> None:
    """In a child, before any FMU code runs: the memory limit (no more than the hard limit it inherits: a parent
    under `ulimit -v` below it would make setrlimit fail and every child with it), and SIGKILL when the parent
    dies."""
    hard = resource.getrlimit(resource.RLIMIT_AS)[1]
    if hard != resource.RLIM_INFINITY:
        memory_limit = min(memory_limit, hard)
    resource.setrlimit(resource.RLIMIT_AS, (memory_limit, memory_limit))
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent:      # the parent died before prctl took effect
        os._exit(1)


def extraction_dir() -> Path:
    """A fresh folder for a child's extracted FMU, named after this (the parent) process."""
    return owned_tempdir(PREFIX)


def _serve(conn, factory, args: dict, progress, memory_limit: int, parent: int, passed: tuple):
    """The child: factory(**args) (an FmuComponent, a learn.fmu_learner.FmuLearner), then one request after
    another: (verb, args) calls its method `verb` (or reads the attribute), None closes it. An exception of a
    `passed` class goes back as itself, any other as its message."""
    limit_child(memory_limit, parent)
    try:
        obj = factory(**args)
    except Exception as e:
        conn.send(("error", str(e)))
        return
    obj.progress = progress.get_obj()       # the stepper writes into shared memory
    conn.send("ready")                      # the step clock starts now, not while Python imports
    while True:
        try:
            request = conn.recv()
        except EOFError:
            return
        if request is None:
            obj.close()
            return
        verb, args = request
        try:
            value = getattr(obj, verb)
            conn.send(("ok", value(*args) if callable(value) else value))
        except passed as e:
            conn.send(("raised", e))
        except Exception as e:      # FmuError, or an FMI call that failed: a message, not a dead child
            conn.send(("error", str(e)))


class Child:
    """One object made and called in a spawned child process (limit_child), each call watched: a crash, exit()
    or hang in the child is an FmuError naming the last good time, not the end of the caller. `progress` counts
    the steps of the current call (shared memory); `step` [s] turns it into the time named."""

    def __init__(self, factory, args: dict, name: str, role: str, step: float, memory_limit: int,
                 step_timeout: float, call_timeout: float, timeout_key: str, passed: tuple = ()):
        self.factory, self.args, self.name, self.role, self.step = factory, args, name, role, step
        self.memory_limit, self.step_timeout, self.call_timeout = int(memory_limit), step_timeout, call_timeout
        self.timeout_key, self.passed = timeout_key, passed
        self._ctx = mp.get_context("spawn")
        self._proc = None
        self.progress = self._ctx.Value(ctypes.c_size_t, 0)

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    def spawn(self, **more):
        """A new child, its object made from the arguments and `more`."""
        self._conn, child = self._ctx.Pipe()
        self._proc = self._ctx.Process(target=_serve, args=(child, self.factory, {**self.args, **more}, self.progress,
                                                            self.memory_limit, os.getpid(), self.passed), daemon=True)
        self._proc.start()
        child.close()
        try:
            hello = self._conn.recv() if self._conn.poll(STARTUP_TIMEOUT) else None
        except EOFError:
            hello = None
        if hello != "ready":
            self.kill()
            if isinstance(hello, tuple):         # the child could not open the FMU: its message
                raise FmuError(hello[1])
            raise FmuError(f"{self.name}: the {self.role} process did not start within {STARTUP_TIMEOUT:g} s")

    def call(self, verb: str, args: tuple = (), k0: int = 0):
        """One request to the child, watched for hangs and crashes; k0: the steps done before this call (for the
        time a message names)."""
        self.progress.value = 0
        self._conn.send((verb, args))
        start = last_change = time.monotonic()
        last = 0
        while not self._conn.poll(0.02):
            now = time.monotonic()
            done = self.progress.value
            if done != last:
                last, last_change = done, now
            if not self._proc.is_alive():
                break
            stuck, too_long = now - last_change > self.step_timeout, now - start > self.call_timeout
            if stuck or too_long:
                self.kill()
                why = (f"no progress for {now - last_change:.1f} s (a step hangs)" if stuck
                       else f"the iteration took over {self.call_timeout:g} s ({self.timeout_key})")
                raise FmuError(f"{self.name}: {why}; last good time t = {(k0 + last) * self.step:.6g} s")
        if self._conn.poll(0):
            try:
                status, payload = self._conn.recv()
            except EOFError:
                status, payload = "dead", None
            if status == "ok":
                return payload
            if status == "raised":
                raise payload
            if status == "error":
                raise FmuError(payload)
        self._proc.join(1.0)
        code = self._proc.exitcode
        why = (f"was killed by {signal.Signals(-code).name}" if code is not None and code < 0
               else f"ended with exit status {code}")
        self.kill()
        raise FmuError(f"{self.name}: the {self.role} process {why} (memory limit "
                       f"{self.memory_limit // 1024 ** 2} MiB); last good time t = "
                       f"{(k0 + self.progress.value) * self.step:.6g} s")

    def kill(self):
        """End the child now. One that did not exit by itself cannot have removed what it extracted for itself:
        that is swept (a child that was told to stop and exited with status 0 cleaned up)."""
        if self._proc is not None:
            exited = not self._proc.is_alive() and self._proc.exitcode == 0
            self._proc.kill()
            self._proc.join(2.0)
            self._proc = None
            self._conn.close()
            if not exited:
                sweep_stale()

    def close(self):
        if self.alive:
            try:
                self._conn.send(None)
                self._proc.join(2.0)
            except (OSError, BrokenPipeError):
                pass
        self.kill()


class IsolatedFmu(FmuInterface):
    """roles.Plant with its FMU in a child process: the description is read here, the binary
    is loaded and stepped only in the child (an FmuComponent there)."""

    def __init__(self, path, varmap=None, parameters=None, step_timeout: float = STEP_TIMEOUT,
                 iteration_timeout: float = ITERATION_TIMEOUT, memory_limit: int = MEMORY_LIMIT, role: str = "plant",
                 **kwargs):
        described = {k: v for k, v in kwargs.items() if k in ("inputs", "outputs", "required", "step")}
        super().__init__(path, varmap, parameters, **described)
        self._child = Child(FmuComponent, dict(path=path, varmap=varmap, **kwargs), self.path.name, role, self.step,
                            memory_limit, step_timeout, iteration_timeout, "plant.iteration_timeout")
        self.role = role
        self._unzipdir = None
        self._k0, self._elapsed = 0, None        # a continued run's start, and where it is now [steps]

    def _spawn(self):
        self._unzipdir = extraction_dir()
        try:
            self._child.spawn(parameters=self.parameters, unzipdir=self._unzipdir)
        except FmuError:
            self._kill()
            raise

    def simulate(self, inputs, n=None, overrides=None, mode="reset"):
        """FmuComponent.simulate in the child; a "continue" after the child was lost is refused there."""
        if not self._child.alive:
            self._spawn()
        self._k0 = self._elapsed if mode == "continue" and self._elapsed is not None else 0
        self._elapsed = None
        out = self._call("simulate", (inputs, n, overrides, mode))
        if mode != "reset":       # where the stream is now (the child's FmuComponent.elapsed), for messages
            self._elapsed = self._k0 + len(next(iter(out.values()))) if out else None
        return out

    def get_state(self) -> tuple[bytes, int]:
        """FmuComponent.get_state in the child."""
        if not self._child.alive:
            raise FmuError(f"{self.path.name}: no running stream to take the state of (the {self.role} process is gone)")
        return self._call("get_state", ())

    def set_state(self, data: bytes, elapsed: int, overrides: dict | None = None) -> None:
        """FmuComponent.set_state in the child (a new one where there is none)."""
        if not self._child.alive:
            self._spawn()
        self._k0 = 0
        self._call("set_state", (data, elapsed, overrides))
        self._elapsed = int(elapsed)

    def _call(self, verb: str, args: tuple):
        try:
            return self._child.call(verb, args, self._k0)
        except FmuError:
            if not self._child.alive:
                self._kill()
            raise

    def _kill(self):
        self._elapsed = None
        self._child.kill()
        if self._unzipdir is not None:
            shutil.rmtree(self._unzipdir, ignore_errors=True)
            self._unzipdir = None

    def close(self):
        self._child.close()
        self._kill()
