"""Desired trajectories: the paper's random NURBS curves (Section 3.3, Eq. 9).

Control points have abscissae t_i spaced by dt_i = 0.01 + U(0.02, 0.04) s and ordinates
from N(25, 10). The curve is a cubic NURBS through those control points (random weights
in [0.5, 1.5], clamped uniform knots), resampled on the sample grid, mapped to the
stage's range (0-60 um), and low-passed without phase shift (forward-backward
Butterworth) with a cut-off lowered until the peak speed is within the limit.
It starts exactly at rest at `low` and ends at rest there too, so every repetition of a
task begins from the same state. The zero-phase filter rings where the curve leaves and
rejoins the rest level, so x_d dips below `low` by up to a few tenths of a micrometre
(seed 1000: -0.09 um) and its top is up to that much below `high`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_SAMPLES = 10_000_000   # samples of a trajectory (NURBS, CSV, wave or scan): 1000 s at 0.1 ms


def check_samples(n: float, what: str) -> int:
    """n as a sample count, or ValueError naming `what` when it is over MAX_SAMPLES: checked before the arrays are
    made (a scan of 1e9 lines asked numpy for 7.3 TiB)."""
    if not n <= MAX_SAMPLES:
        raise ValueError(f"{what} is {n:.6g} samples, more than the {MAX_SAMPLES} a trajectory may have")
    return int(n)


@dataclass(frozen=True)
class NurbsSpec:
    """Parameters of a random NURBS trajectory (units: s, um, um/s)."""
    seed: int = 0
    duration: float = 2.0
    sample_time: float = 1e-4
    low: float = 0.0
    high: float = 60.0
    mean: float = 25.0
    std: float = 10.0
    dt_min: float = 0.03          # 0.01 + rand(0.02, 0.04), the paper's Eq. (9)
    dt_max: float = 0.05
    max_speed: float = 1500.0
    cutoff: float = 20.0          # starting cut-off of the zero-phase filter [Hz]
    rest: float = 0.1             # time at rest at the start and the end [s]


def _nurbs_curve(points: np.ndarray, weights: np.ndarray, n_eval: int, degree: int = 3) -> np.ndarray:
    """Evaluate a clamped, uniform-knot NURBS curve of d-D control points (d = 2: (t, x); 3: (t, x, y))."""
    from scipy.interpolate import BSpline
    n = len(points)
    inner = np.linspace(0, 1, n - degree + 1)
    knots = np.concatenate([np.zeros(degree), inner, np.ones(degree)])
    u = np.linspace(0, 1, n_eval)
    homogeneous = np.column_stack([points * weights[:, None], weights])
    curve = BSpline(knots, homogeneous, degree)(u)
    return curve[:, :-1] / curve[:, -1:]


def random_nurbs(spec: NurbsSpec = NurbsSpec()) -> tuple[np.ndarray, np.ndarray]:
    """Return (t, x_d): a seeded random NURBS trajectory on the sample grid."""
    rng = np.random.default_rng(spec.seed)
    n_samples = int(round(spec.duration / spec.sample_time))
    t = np.arange(n_samples) * spec.sample_time
    moving = spec.duration - 2 * spec.rest
    if moving <= 0:
        raise ValueError(f"duration {spec.duration} s leaves no time to move after rest {spec.rest} s at each end")
    ts = [0.0]
    while ts[-1] < moving or len(ts) < 6:   # a cubic needs a few points
        ts.append(ts[-1] + rng.uniform(spec.dt_min, spec.dt_max))
    ts = np.array(ts) * (moving / ts[-1])
    xs = rng.normal(spec.mean, spec.std, len(ts))
    xs[:2] = xs[-2:] = xs.min()                     # rest at the bottom at both ends
    weights = rng.uniform(0.5, 1.5, len(ts))
    curve = _nurbs_curve(np.column_stack([ts, xs]), weights, 20 * len(ts) + 1000)
    return t, rest_shaped(curve[:, 0], curve[:, 1], spec, spec.low, spec.high)


def rest_shaped(tc: np.ndarray, vc: np.ndarray, spec, low: float, high: float) -> np.ndarray:
    """One coordinate vc(tc) of a NURBS curve (tc from 0 over the moving time) on the sample grid of
    spec (duration, sample_time, rest, max_speed, cutoff): at rest for spec.rest at each end, speed
    limited, mapped to [low, high] and starting exactly at rest at `low`."""
    n_samples = int(round(spec.duration / spec.sample_time))
    n_move = int(round((spec.duration - 2 * spec.rest) / spec.sample_time))
    tm = np.arange(n_move) * spec.sample_time
    xm = np.interp(tm, tc, vc)
    lo = xm.min()
    x = np.full(n_samples, lo)
    i0 = int(round(spec.rest / spec.sample_time))
    x[i0:i0 + n_move] = xm
    x = _speed_limited(x, spec)
    x = low + (x - x.min()) * (high - low) / (x.max() - x.min())
    x = _speed_limited(x, spec)
    x -= x[0] - low                                 # start exactly at rest at `low`
    return x


def _speed_limited(x: np.ndarray, spec: NurbsSpec) -> np.ndarray:
    from scipy import signal      # deferred: scipy.signal takes longer to import than numpy itself
    fs = 1.0 / spec.sample_time
    cutoff = spec.cutoff
    while True:
        sos = signal.butter(2, cutoff, fs=fs, output="sos")
        y = signal.sosfiltfilt(sos, x)
        if np.max(np.abs(np.diff(y))) * fs <= spec.max_speed or cutoff < 0.2:
            return y
        cutoff *= 0.8


def resampled(time: np.ndarray, x_d: np.ndarray, step: float, min_samples: int, max_samples: int):
    """(t, x_d) of a tabulated trajectory on the sample grid, after checking the table: finite values,
    strictly increasing time, and between min_samples and max_samples samples on the grid.
    ValueError says what is wrong."""
    time, x_d = np.atleast_1d(np.asarray(time, float)), np.atleast_1d(np.asarray(x_d, float))
    if len(time) < 2:
        raise ValueError(f"has {len(time)} row(s); a trajectory needs at least 2")
    for name, col in (("time", time), ("x_d", x_d)):
        bad = np.nonzero(~np.isfinite(col))[0]
        if len(bad):
            raise ValueError(f"{name} in data row {bad[0] + 1} is not a finite number")
    back = np.nonzero(np.diff(time) <= 0)[0]
    if len(back):
        raise ValueError(f"time is not strictly increasing at data row {back[0] + 2} "
                         f"({time[back[0]]:.9g} s, then {time[back[0] + 1]:.9g} s)")
    n = int(np.floor((time[-1] - time[0]) / step + 0.5)) + 1
    if not min_samples <= n <= max_samples:
        raise ValueError(f"spans {time[-1] - time[0]:.6g} s: {n} samples of {step:g} s, expected "
                         f"{min_samples} to {max_samples}")
    t = np.arange(n) * step
    return t, np.interp(t + time[0], time, x_d)
