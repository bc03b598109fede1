"""Training data for the DNN: the plant run on seeded random NURBS trajectories (Eq. 9)."""
from __future__ import annotations

import hashlib

import numpy as np

from ..axes import SINGLE
from ..trajectories import NurbsSpec, random_nurbs
from .family import family_trajectory


def collect(plant, seeds, duration: float, log=print, drive: str = "x_r", family=None) -> dict:
    """Run `plant` on NURBS trajectories fed to `drive` and record x; {"x": [...], "x_r": [...]}.

    drive = "x_r": the closed loop with x_r = x_d (Offline-DNN data); drive = "u_ff": an open
    loop driven by a voltage trajectory (Forward-DNN data; 0-60 um maps to 0-60 V at the
    stage's 1 um/V static gain). The targets (key "x_r" either way) are what was fed in. family: a
    dnn.family.Family, whose task waves replace the NURBS."""
    return collect_axes(plant, SINGLE, seeds, duration, log, drive, family)[0]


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


def training_trajectory(seed, duration: float, sample_time: float, axes=SINGLE,
                        family=None) -> tuple[np.ndarray, np.ndarray]:
    """(t, x) of training run `seed`: the NURBS of Eq. 9 for one axis (or the task waves of `family`, a
    dnn.family.Family); for several (N, axes), the 2-D NURBS of reflearn.scans.random_nurbs_2d with
    SCAN_TRAINING (all axes at once). What collect() and collect_axes() feed the plant and what
    `reflearn trial excite` writes as a real stage's tables."""
    if not axes.multi:
        if family is not None:
            return family_trajectory(family, seed, duration, sample_time)
        return random_nurbs(NurbsSpec(seed=int(seed), duration=duration, sample_time=sample_time))
    from ..scans import Nurbs2DSpec, random_nurbs_2d
    return random_nurbs_2d(Nurbs2DSpec(seed=int(seed), duration=duration, sample_time=sample_time, **SCAN_TRAINING))


def collect_axes(plant, axes, seeds, duration: float, log=print, drive: str = "x_r", family=None) -> list[dict]:
    """collect() on every axis of `plant` at once: the training trajectories of `axes` (training_trajectory:
    for a scan the 2-D NURBS, x_r = x_d on every axis) fed to each axis's `drive`; one {"x", "x_r"} table
    per axis."""
    out = [{"x": [], "x_r": []} for _ in axes.names]
    for i, seed in enumerate(seeds, 1):
        t, signal_in = training_trajectory(seed, duration, plant.step, axes, family)
        inputs = axes.named_columns(reference=signal_in) if drive == "x_r" else \
            {**axes.named_columns(reference=np.zeros_like(signal_in)), **axes.named_columns(feedforward=signal_in)}
        measured = plant.simulate(inputs)
        for k, s in enumerate(axes.signals):
            out[k]["x"].append(measured[s.measured])
            out[k]["x_r"].append(axes.column(signal_in, k))
        what = f"2-D NURBS seed {seed}, every axis" if axes.multi else \
            f"{'NURBS' if family is None else 'task waves'} seed {seed}"
        log(f"  collected run {i}/{len(seeds)} ({what}, {len(t)} samples, driving {drive})")
    return out
