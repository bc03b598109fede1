"""Run an FMI 2.0 co-simulation FMU under libcosim (the Open Simulation Platform's C++
master, through libcosimpy), sample by sample, for cross-checks against our master."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def run_libcosim(fmu: str | Path, inputs: dict[str, np.ndarray], outputs: list[str], step: float,
                 parameters: dict[str, float] | None = None) -> dict[str, np.ndarray]:
    """Step `fmu` len(inputs) - 1 times; output sample k (k >= 1) is at t_k = k * step.

    Sample 0 is not observable before the first step under libcosim and is NaN.
    Input sample k is held during [t_k, t_k+1), as in reflearn.fmi.component.FmuComponent.simulate.
    """
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    fmu = Path(fmu).resolve()
    if not fmu.exists():
        raise FileNotFoundError(fmu)
    ex = CosimExecution.from_step_size(step_size=int(round(step * 1e9)))
    slave = CosimLocalSlave(fmu_path=str(fmu), instance_name="plant")
    if not slave.ptr():
        raise RuntimeError(f"libcosim could not load {fmu}")
    idx = ex.add_local_slave(local_slave=slave)
    vr = {v.name.decode(): v.reference for v in ex.slave_variables(idx)}
    for name, value in (parameters or {}).items():
        if isinstance(value, int) and not isinstance(value, bool):
            ex.integer_initial_value(idx, vr[name], value)
        else:
            ex.real_initial_value(idx, vr[name], float(value))
    manip = CosimManipulator.create_override()
    ex.add_manipulator(manipulator=manip)
    obs = CosimObserver.create_last_value()
    ex.add_observer(observer=obs)
    names = list(inputs)
    in_vrs = [vr[n] for n in names]
    out_vrs = [vr[n] for n in outputs]
    u = np.column_stack([np.asarray(inputs[n], float) for n in names])
    n = len(u)
    y = np.full((n, len(outputs)), np.nan)
    for k in range(n - 1):
        manip.slave_real_values(idx, in_vrs, [float(v) for v in u[k]])
        if not ex.step():
            raise RuntimeError(f"libcosim step failed at t = {k * step:g} s")
        y[k + 1] = obs.last_real_values(idx, out_vrs)
    return {name: y[:, j] for j, name in enumerate(outputs)}
