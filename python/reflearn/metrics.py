"""Tracking-error metrics of the paper, Eqs. (39)-(42). Units follow the inputs (um)."""
from __future__ import annotations

import numpy as np

RAVER_FLOOR = 0.01  # e_raver skips samples with |x_d| below this share of max|x_d| (Eq. 42 divides by x_d)


def tracking_metrics(x: np.ndarray, x_d: np.ndarray) -> dict[str, float]:
    """e_max (Eq. 40), e_rms (Eq. 41), e_raver in percent (Eq. 42), for e = x - x_d (Eq. 39).

    Eq. (42) is undefined where x_d = 0 (our trajectories start and end at rest at 0 um),
    so e_raver averages over the samples where |x_d| >= RAVER_FLOOR * max|x_d|.
    """
    x = np.asarray(x, dtype=float)
    x_d = np.asarray(x_d, dtype=float)
    if x.shape != x_d.shape:
        raise ValueError(f"x has shape {x.shape} but x_d has shape {x_d.shape}")
    with np.errstate(over="ignore", invalid="ignore"):       # an overflow is an Inf metric, not a warning
        return _metrics(x - x_d, x_d)


def _metrics(e: np.ndarray, x_d: np.ndarray) -> dict:
    mask = np.abs(x_d) >= RAVER_FLOOR * np.max(np.abs(x_d)) if np.any(x_d) else np.zeros_like(x_d, bool)
    raver = float(np.mean(np.abs(e[mask]) / np.abs(x_d[mask])) * 100) if mask.any() else float("nan")
    return {"e_max": float(np.max(np.abs(e))), "e_rms": float(np.sqrt(np.mean(e ** 2))), "e_raver": raver}


def contour_metrics(x: np.ndarray, x_d: np.ndarray) -> dict[str, float]:
    """The 2-D (k-D) contour error of (N, k) positions: e = |p - p_d|, the distance of the measured point
    from the desired one; e_max, e_rms as above, e_raver relative to |p_d|."""
    x, x_d = np.asarray(x, dtype=float), np.asarray(x_d, dtype=float)
    if x.shape != x_d.shape or x.ndim != 2:
        raise ValueError(f"x has shape {x.shape} but x_d has shape {x_d.shape}, expected the same (N, axes)")
    with np.errstate(over="ignore", invalid="ignore"):
        return _metrics(np.linalg.norm(x - x_d, axis=1), np.linalg.norm(x_d, axis=1))


def run_metrics(axes, x: np.ndarray, x_d: np.ndarray) -> dict:
    """The metrics of one iteration of a run on `axes` (reflearn.axes.Axes): tracking_metrics for one
    axis; for several, the contour error's, with each axis's tracking_metrics under "axes"."""
    if not axes.multi:
        return tracking_metrics(x, x_d)
    return {**contour_metrics(x, x_d),
            "axes": {a: tracking_metrics(x[:, i], x_d[:, i]) for i, a in enumerate(axes.names)}}
