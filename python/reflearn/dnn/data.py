"""Training data for the DNN: the plant run on seeded random NURBS trajectories (Eq. 9)."""
from __future__ import annotations

import hashlib

import numpy as np

from ..axes import SINGLE
from ..trajectories import NurbsSpec, random_nurbs


def collect(plant, seeds, duration: float, log=print, drive: str = "x_r") -> dict:
    """Run `plant` on NURBS trajectories fed to `drive` and record x; {"x": [...], "x_r": [...]}.

    drive = "x_r": the closed loop with x_r = x_d (Offline-DNN data); drive = "u_ff": an open
    loop driven by a voltage trajectory (Forward-DNN data; 0-60 um maps to 0-60 V at the
    stage's 1 um/V static gain). The targets (key "x_r" either way) are what was fed in."""
    xs, targets = [], []
    for i, seed in enumerate(seeds, 1):
        t, signal_in = training_trajectory(seed, duration, plant.step)
        inputs = {drive: signal_in} if drive == "x_r" else {"x_r": np.zeros_like(signal_in), drive: signal_in}
        xs.append(plant.simulate(inputs)["x"])
        targets.append(signal_in)
        log(f"  collected run {i}/{len(seeds)} (NURBS seed {seed}, {len(t)} samples, driving {drive})")
    return {"x": xs, "x_r": targets}


def data_hash(data: dict) -> str:
    h = hashlib.sha256()
    for a, b in zip(data["x"], data["x_r"]):
        h.update(np.ascontiguousarray(a).tobytes())
        h.update(np.ascontiguousarray(b).tobytes())
    return h.hexdigest()


# The 2-D NURBS of a scan's training runs (reflearn.scans.Nurbs2DSpec fields): a wider band than the
# spec's defaults (cut-off 20 Hz, control points 30-50 ms apart), so that a raster's 50 Hz turn-arounds
# lie within the data. Tried on scenarios/raster_xy.toml's Offline-DNN (contour e_rms of its scan):
# defaults 0.526 um; cut-off 40/60/80/120 Hz with points 10-30 ms apart 0.30-0.34 um; a wider
# position spread or a higher speed limit changed nothing. Part of the models' key (dnn.store).
SCAN_TRAINING = {"cutoff": 60.0, "dt_min": 0.015, "dt_max": 0.03}


def training_trajectory(seed, duration: float, sample_time: float, axes=SINGLE) -> tuple[np.ndarray, np.ndarray]:
    """(t, x) of training run `seed`: the NURBS of Eq. 9 for one axis; for several (N, axes), the 2-D NURBS
    of reflearn.scans.random_nurbs_2d with SCAN_TRAINING (all axes at once). What collect() and
    collect_axes() feed the plant and what `reflearn trial excite` writes as a real stage's tables."""
    if not axes.multi:
        return random_nurbs(NurbsSpec(seed=int(seed), duration=duration, sample_time=sample_time))
    from ..scans import Nurbs2DSpec, random_nurbs_2d
    return random_nurbs_2d(Nurbs2DSpec(seed=int(seed), duration=duration, sample_time=sample_time, **SCAN_TRAINING))


def collect_axes(plant, axes, seeds, duration: float, log=print) -> list[dict]:
    """Run a multi-axis `plant` in closed loop on 2-D NURBS trajectories (x_r = x_d on every axis at
    once, reflearn.scans.random_nurbs_2d with SCAN_TRAINING) and record each axis; one collect()-style
    table per axis."""
    out = [{"x": [], "x_r": []} for _ in axes.names]
    for i, seed in enumerate(seeds, 1):
        t, xy = training_trajectory(seed, duration, plant.step, axes)
        measured = plant.simulate(axes.named_columns(reference=xy))
        for k, s in enumerate(axes.signals):
            out[k]["x"].append(measured[s.measured])
            out[k]["x_r"].append(xy[:, k])
        log(f"  collected run {i}/{len(seeds)} (2-D NURBS seed {seed}, {len(t)} samples, all axes)")
    return out
