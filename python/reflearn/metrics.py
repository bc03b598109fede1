"""Tracking-error metrics of the paper, Eqs. (39)-(42), and as stage users quote them. Units follow the inputs (um)."""
from __future__ import annotations

import numpy as np

from .signals import zero_phase_lowpass

RAVER_FLOOR = 0.01  # e_raver skips samples with |x_d| below this share of max|x_d| (Eq. 42 divides by x_d)
# the metrics as stage users quote them: e_rms and e_max in % of x_d's peak-to-peak, and [um] over a scan window;
# then e_rms split at the band a learner corrects (band_split): what it can still learn and what it never will
QUOTED = ("e_rms_pp", "e_max_pp", "e_rms_window", "e_max_window", "e_rms_in_band", "e_rms_above_band", "e_rms_cycle")


def tracking_metrics(x: np.ndarray, x_d: np.ndarray, window: np.ndarray | None = None) -> dict[str, float]:
    """e_max (Eq. 40), e_rms (Eq. 41), e_raver in percent (Eq. 42), for e = x - x_d (Eq. 39); then
    e_rms_pp and e_max_pp: e_rms and e_max in percent of x_d's peak-to-peak (max - min; NaN for a constant
    x_d), and with a scan window (a boolean mask of the samples, reflearn.waves: a scan line's linear parts
    away from its turn-arounds) e_rms_window and e_max_window [um] over it (NaN where it holds no sample).

    Eq. (42) is undefined where x_d = 0 (our trajectories start and end at rest at 0 um),
    so e_raver averages over the samples where |x_d| >= RAVER_FLOOR * max|x_d|.
    """
    x = np.asarray(x, dtype=float)
    x_d = np.asarray(x_d, dtype=float)
    if x.shape != x_d.shape:
        raise ValueError(f"x has shape {x.shape} but x_d has shape {x_d.shape}")
    if window is not None and np.shape(window) != x_d.shape:
        raise ValueError(f"the scan window has shape {np.shape(window)} but x_d has shape {x_d.shape}")
    with np.errstate(over="ignore", invalid="ignore"):       # an overflow is an Inf metric, not a warning
        e = x - x_d
        out = _metrics(e, x_d)
        return {**out, **_quoted(e, x_d, out, window)}


def band_split(x: np.ndarray, x_d: np.ndarray, band_hz: float, sample_time: float) -> dict[str, float]:
    """e_rms_in_band and e_rms_above_band [um]: the rms of e = x - x_d below band_hz [Hz] (the zero-phase low-pass
    of reflearn.signals, the filter the learners' Q is) and of the rest, shape (N,) each; their squares add up
    to e_rms^2 within some 20 % (the filter's transition band counts in both)."""
    e = np.asarray(x, float) - np.asarray(x_d, float)
    low = zero_phase_lowpass(e, band_hz, sample_time)
    return {"e_rms_in_band": float(np.sqrt(np.mean(low ** 2))),
            "e_rms_above_band": float(np.sqrt(np.mean((e - low) ** 2)))}


def _quoted(e: np.ndarray, x_d: np.ndarray, m: dict, window: np.ndarray | None) -> dict:
    """The QUOTED metrics of e = x - x_d (m: its tracking metrics); the window's only where one is given."""
    span = float(np.max(x_d) - np.min(x_d)) if x_d.size else 0.0
    out = {"e_rms_pp": m["e_rms"] / span * 100 if span > 0 else float("nan"),
           "e_max_pp": m["e_max"] / span * 100 if span > 0 else float("nan")}
    if window is not None:
        inside = e[np.asarray(window, bool)]
        out["e_rms_window"] = float(np.sqrt(np.mean(inside ** 2))) if inside.size else float("nan")
        out["e_max_window"] = float(np.max(np.abs(inside))) if inside.size else float("nan")
    return out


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


def run_metrics(axes, x: np.ndarray, x_d: np.ndarray, window: np.ndarray | None = None) -> dict:
    """The metrics of one iteration of a run on `axes` (reflearn.axes.Axes): tracking_metrics for one
    axis (over the scan `window` of a scan line too, where it has one); for several, the contour error's,
    with each axis's tracking_metrics under "axes"."""
    if not axes.multi:
        return tracking_metrics(x, x_d, window)
    return {**contour_metrics(x, x_d),
            "axes": {a: tracking_metrics(x[:, i], x_d[:, i]) for i, a in enumerate(axes.names)}}
