"""The Python API: what `reflearn run`, `validate` and `identify` do, as functions that return results.

    >>> import reflearn
    >>> result = reflearn.run("scenarios/hybrid.toml", run__iterations=3)
    >>> result.e_rms("Hybrid")                    # [um] per iteration
    >>> result.signals("Hybrid")["x_r"]           # the kept iteration's reference
    >>> result.plot()                             # e_rms per iteration, every method

A scenario key is given as a keyword with `__` for its dot (``run__iterations=3`` is ``--set
run.iterations=3``), or in `overrides` as ``{"run.iterations": 3}``; values are Python numbers, strings,
booleans, lists and dicts, written as the TOML the command line takes.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np


def _toml(value) -> str:
    """A Python value as a TOML value (what `--set key=VALUE` takes)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"{value!r}: a scenario value is a finite number")
        return repr(value)
    if isinstance(value, (str, Path)):
        return json.dumps(str(value))
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"{value!r}: not a TOML value (a number, string, boolean, list or dict)")


def _sets(overrides: dict | None, keys: dict) -> list[str]:
    pairs = {**(overrides or {}), **{k.replace("__", "."): v for k, v in keys.items()}}
    return [f"{k}={_toml(v)}" for k, v in pairs.items()]


@dataclass
class RunResult:
    """A finished run: its folder, its metrics (results.RunMetrics) and the scenario it ran.

    Attributes
    ----------
    folder : Path
        The run folder (report.md, metrics.json, one folder of iteration files per method).
    metrics : reflearn.results.RunMetrics
        metrics.json as objects: ``metrics.methods[name].iterations[j - 1].e_rms`` and so on.
    scenario : reflearn.scenario.Scenario
        The resolved scenario.
    """
    folder: Path
    metrics: object
    scenario: object

    @property
    def methods(self) -> list[str]:
        """The methods' names, in the scenario's order."""
        return list(self.metrics.methods)

    def e_rms(self, method: str) -> np.ndarray:
        """e_rms [um] of each iteration of `method` (Eq. 39)."""
        return np.array([it.e_rms for it in self._method(method).iterations])

    def signals(self, method: str, iteration: int | None = None) -> dict[str, np.ndarray]:
        """One iteration's signals (time, x_d, x_r, x, u_ff...; a scan's per axis), by default the kept one."""
        from .results import RunFolder
        j = iteration if iteration is not None else self._method(method).final_iteration
        if not j:
            raise ValueError(f"method {method!r} ran no iteration ({self._method(method).message})")
        return RunFolder(self.folder).read_iteration(method, j)

    def to_pandas(self):
        """The per-iteration metrics as a pandas DataFrame, one row per method and iteration (needs pandas)."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("RunResult.to_pandas needs pandas: pip install pandas") from None
        rows = [{"method": name, "iteration": j, **{k: v for k, v in vars(it).items() if np.isscalar(v)}}
                for name, entry in self.metrics.methods.items() for j, it in enumerate(entry.iterations, 1)]
        return pd.DataFrame(rows)

    def plot(self, ax=None):
        """e_rms per iteration of every method on a log scale; returns the matplotlib Axes."""
        import matplotlib.pyplot as plt
        ax = ax or plt.subplots(figsize=(6, 4))[1]
        for name in self.methods:
            e = self.e_rms(name)
            ax.semilogy(np.arange(1, len(e) + 1), e, marker="o", label=name)
        ax.set_xlabel("iteration")
        ax.set_ylabel("e_rms [um]")
        ax.legend()
        return ax

    def _method(self, name: str):
        if name not in self.metrics.methods:
            raise KeyError(f"no method {name!r} in {self.folder} (methods: {', '.join(self.methods)})")
        return self.metrics.methods[name]


def run(scenario, *, out=None, resume: bool = False, quiet: bool = True, overrides: dict | None = None,
        sets: list[str] = (), force: bool = False, **keys) -> RunResult:
    """Run a scenario, as `reflearn run` does, and return its result.

    Parameters
    ----------
    scenario : str or Path
        A scenario file (TOML; keys in scenarios/README.md).
    out : str or Path, optional
        The run folder (default results/NAME).
    resume : bool
        Continue the interrupted run in `out` from its last checkpoint.
    quiet : bool
        No progress lines on stderr.
    overrides : dict, optional
        Scenario keys by their dotted names, e.g. ``{"run.iterations": 3}``.
    sets : list of str
        Overrides as the command line's ``--set`` takes them: ``"run.iterations=3"`` (a TOML value).
    force : bool
        Write into an ``out`` that holds another run or other files (never a trial folder, a link or a
        device), as ``--force``.
    **keys
        Scenario keys with ``__`` for the dot, e.g. ``run__iterations=3``.

    Returns
    -------
    RunResult

    Raises
    ------
    reflearn.scenario.ScenarioError
        A bad scenario or value; the message names the file and the key.
    reflearn.outputs.OutputRefused
        ``out`` holds another run, a trial or other files (without ``force``), or is a link or a device.
    """
    from . import scenario as scenarios
    from .master import run_scenario
    from .results import RunFolder
    assignments = list(sets) + _sets(overrides, keys)
    if out is not None:
        assignments.append(f"run.out={_toml(out)}")
    resolved = scenarios.load(scenario, assignments)
    root = run_scenario(resolved, file=str(scenario), quiet=quiet, resume=resume, force=force)
    return RunResult(Path(root), RunFolder(root).read_metrics(), resolved)


def validate(fmu, map: dict | None = None, scales: dict | None = None, *, step: float | None = None,
             identify: bool = False, timeout: float = 60.0):
    """Check whether a stage FMU can be driven this way, as `reflearn validate` does.

    Parameters
    ----------
    fmu : str or Path
        The FMU archive.
    map : dict, optional
        Our signal -> the FMU's variable, e.g. ``{"x_r": "setpoint", "x": "position"}``.
    scales : dict, optional
        Our signal -> scale (value_fmu = value_ours * scale).
    step : float, optional
        The communication step [s] where the FMU has no DefaultExperiment stepSize.
    identify : bool
        Also identify the loop and predict which learners converge on it.
    timeout : float
        Seconds the FMU's code may take in its child process.

    Returns
    -------
    reflearn.tools.validate.Report
        ``.ok`` (it can be driven), ``.checks``, ``.to_json()``.
    """
    from .tools.validate import validate as check
    return check(fmu, dict(map or {}), dict(scales or {}), timeout=timeout, step=step, identify=identify)


def identify(scenario, *, out=None, plot: bool = False, overrides: dict | None = None, **keys) -> dict:
    """Identify the scenario's closed loop (x_r -> x, u_ff -> x) as FIR models, as `reflearn identify` does.

    Parameters
    ----------
    scenario : str or Path
        A scenario file; its [plant] and [identify] sections are used.
    out : str or Path, optional
        Where the models go (default models/ident-NAME).
    plot : bool
        Also write the Bode plot (out/bode.png).
    overrides, **keys
        Scenario keys, as for `run`.

    Returns
    -------
    dict
        The summary of each identified channel (bandwidth, delay, DC gain...), as identify.json holds it.
    """
    from . import scenario as scenarios
    from .tools.identify import identify as ident
    resolved = scenarios.load(scenario, _sets(overrides, keys))
    folder = Path(out) if out else Path("models") / f"ident-{resolved.run.name}"
    return ident(resolved, folder, plot=plot)
