"""A sample-by-sample host for a learner FMU beside the plant FMU (what Simulink or another
FMI master would do with reflearn's RBFNN learner FMU), with fmpy.

Each repetition j: the plant is reset (noise seed base_seed + j, as the master does), the
learner is not; at every sample the learner gets x_d, x_init and the measured x, gives x_r,
and x_r drives the plant's next step.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave

from .archive import safe_extract
from .component import set_values


class _Slave:
    def __init__(self, path: Path, name: str):
        self.md = read_model_description(str(path))
        self.dir = safe_extract(path)
        self.variables = {v.name: v for v in self.md.modelVariables}
        self.vr = {name: v.valueReference for name, v in self.variables.items()}
        self.s = FMU2Slave(guid=self.md.guid, unzipDirectory=str(self.dir),
                           modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.s.instantiate()

    def start(self, parameters: dict):
        self.s.setupExperiment(startTime=0.0)
        set_values(self.s, self.variables, parameters)
        self.s.enterInitializationMode()
        self.s.exitInitializationMode()


def run_learner_fmu(learner_fmu: str | Path, plant_fmu: str | Path, x_d: np.ndarray, x_init: np.ndarray,
                    repetitions: int, sample_time: float, plant_parameters: dict | None = None,
                    learner_parameters: dict | None = None, base_seed: int = 1) -> list[dict]:
    """Returns, per repetition, {"x_r": ..., "x": ...} (um)."""
    n = len(x_d)
    learner, plant = _Slave(Path(learner_fmu), "learner"), _Slave(Path(plant_fmu), "plant")
    learner.start({"period_samples": n, "sample_time": sample_time, **(learner_parameters or {})})
    lv = [learner.vr[k] for k in ("x_d", "x_init", "x")]
    out = []
    t_learner = 0.0
    for j in range(repetitions):
        plant.s.reset()
        plant.start({**(plant_parameters or {}), "noise_seed": base_seed + j})
        x_r, x = np.empty(n), np.empty(n)
        x[0] = plant.s.getReal([plant.vr["x"]])[0]
        for k in range(n):
            learner.s.setReal(lv, [float(x_d[k]), float(x_init[k]), float(x[k])])
            x_r[k] = learner.s.getReal([learner.vr["x_r"]])[0]
            if k + 1 < n:
                plant.s.setReal([plant.vr["x_r"]], [x_r[k]])
                plant.s.doStep(k * sample_time, sample_time)
                x[k + 1] = plant.s.getReal([plant.vr["x"]])[0]
            learner.s.doStep(t_learner, sample_time)
            t_learner += sample_time
        out.append({"x_r": x_r, "x": x})
    for sl in (learner, plant):
        sl.s.terminate()
        sl.s.freeInstance()
    return out
