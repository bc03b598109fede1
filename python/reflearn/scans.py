"""Scan trajectories of an XY stage: raster, Lissajous, spiral, and 2-D random NURBS (DNN training data).

Each returns (t, xy): the sample times and an (N, 2) array of the desired x and y [um], starting and
ending at rest (constant for `rest` seconds at each end), after checking its parameters against the
stage's ScanLimits (stroke per axis, speed and acceleration per axis): a ValueError names the
parameter that breaks a limit. The samples are checked once more against the limits at the end.
`scan(kind, ...)`, what a run uses, also starts each at the stage's rest position (0, 0): a pattern
that starts elsewhere gets a smooth approach move first (`approach`).

- raster: the fast axis x runs lines at `line_rate` (one line = trace and retrace, as in scanning probe
  microscopy), `lines` of them over x_range, at constant speed between turn-arounds; each turn-around is
  half a period of a sine of frequency `bandwidth` (so x_d's turn-arounds stay within that bandwidth,
  and position, velocity and acceleration are continuous); the start and the end are raised-cosine speed
  ramps from and to rest at x_range[0]. The slow axis y steps one line pitch during each turn-around at
  x_range[0] (slow_axis = "step": every trace and retrace at one y, y_range[0] first, y_range[1] last) or
  moves at constant speed through the scan ("ramp"). The must-show raster of issue 18 is the default:
  20 lines at 10 Hz over 60 x 60 um, 50 Hz turn-arounds, 1294 um/s on the lines, 2.2 s at 10 kHz.
- lissajous: x = c_x + a_x sin(2 pi f_x s), y = c_y + a_y sin(2 pi f_y s + phase), run at a warped time
  s(t) whose rate rises smoothly from 0 to 1 over `ramp` and falls back at the end (at rest at both ends).
- spiral: an Archimedean spiral r = radius * s / s_end, theta = 2 pi rate s (constant angular
  speed, `revolutions` turns from the centre outwards), at the same warped time: at rest at the centre
  at the start and on the outer turn at the end.
- random_nurbs_2d: the paper's random NURBS (reflearn.trajectories) with control points (t, x, y) from
  one seed, each coordinate speed limited and mapped to its range, at rest at (x_range[0], y_range[0]).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from .signals import minimum_jerk_shape
from .trajectories import _nurbs_curve, check_samples, rest_shaped


@dataclass(frozen=True)
class ScanLimits:
    """What the stage can do, per axis (units um, um/s, um/s^2). The defaults fit the bundled XYStage:
    a nominal 0-100 um with 10 um headroom on each side (its -30 .. 150 V amplifier reaches about -20 ..
    140 um at k = 1 V/um; the NURBS' zero-phase filter dips a few tenths below its range), speeds and
    accelerations well within what its servos (about 130 Hz) and amplifiers deliver."""
    stroke_x: tuple = (-10.0, 110.0)
    stroke_y: tuple = (-10.0, 110.0)
    max_speed: float = 5000.0
    max_accel: float = 5e6


@dataclass(frozen=True)
class RasterSpec:
    """A raster scan (units s, Hz, um): `lines` lines (trace + retrace) at `line_rate` lines per second."""
    line_rate: float = 10.0
    lines: int = 20
    x_range: tuple = (0.0, 60.0)
    y_range: tuple = (0.0, 60.0)
    bandwidth: float = 50.0       # each turn-around is half a period of a sine at this frequency [Hz]
    slow_axis: str = "step"       # "step" (y moves during the turn-arounds at x_range[0]) or "ramp"
    rest: float = 0.1
    sample_time: float = 1e-4


@dataclass(frozen=True)
class LissajousSpec:
    """A Lissajous figure over x_range x y_range (units s, Hz, rad, um)."""
    freq_x: float = 10.0
    freq_y: float = 11.0
    phase: float = math.pi / 2    # of y against x
    x_range: tuple = (0.0, 60.0)
    y_range: tuple = (0.0, 60.0)
    duration: float = 1.0         # of the figure at full speed (1 / gcd(freq_x, freq_y) closes it)
    ramp: float = 0.05            # time to speed up from rest and to slow down to rest
    rest: float = 0.1
    sample_time: float = 1e-4


@dataclass(frozen=True)
class SpiralSpec:
    """An Archimedean spiral of constant angular speed, from the centre outwards (units s, Hz, um)."""
    revolutions: float = 10.0
    rate: float = 10.0            # revolutions per second
    radius: float = 30.0
    center: tuple = (30.0, 30.0)
    ramp: float = 0.05
    rest: float = 0.1
    sample_time: float = 1e-4


@dataclass(frozen=True)
class Nurbs2DSpec:
    """A random 2-D NURBS trajectory (the paper's Eq. 9 for each coordinate; units s, um, um/s)."""
    seed: int = 0
    duration: float = 2.0
    sample_time: float = 1e-4
    x_range: tuple = (0.0, 60.0)
    y_range: tuple = (0.0, 60.0)
    mean: float = 25.0
    std: float = 10.0
    dt_min: float = 0.03
    dt_max: float = 0.05
    max_speed: float = 1500.0     # per axis
    cutoff: float = 20.0
    rest: float = 0.1


def _positive(kind: str, **values) -> None:
    for name, value in values.items():
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{kind}: {name} = {value!r} must be a positive number")


def _range_in_stroke(kind: str, name: str, rng, stroke, stroke_name: str) -> None:
    lo, hi = rng
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"{kind}: {name} = {tuple(rng)} must be (low, high) with low < high")
    if lo < stroke[0] or hi > stroke[1]:
        raise ValueError(f"{kind}: {name} = {tuple(rng)} um is outside the stage's {stroke_name} = {tuple(stroke)} um")


def _within(kind: str, name: str, value: float, what: str, limit: float, limit_name: str, hint: str) -> None:
    if value > limit * (1 + 1e-9):
        raise ValueError(f"{kind}: {name} needs {what} {value:.6g}, above the stage's {limit_name} = {limit:g} ({hint})")


def check_limits(kind: str, t: np.ndarray, xy: np.ndarray, limits: ScanLimits,
                 hint: str = "slow the scan down") -> None:
    """The sampled trajectory against the limits (finite differences): a ValueError names the limit."""
    dt = t[1] - t[0]
    for j, axis in enumerate("xy"):
        col, stroke = xy[:, j], getattr(limits, f"stroke_{axis}")
        if not np.all(np.isfinite(col)):
            raise ValueError(f"{kind}: {axis} is not finite")
        if col.min() < stroke[0] - 1e-9 or col.max() > stroke[1] + 1e-9:
            raise ValueError(f"{kind}: {axis} spans [{col.min():.6g}, {col.max():.6g}] um, outside "
                             f"stroke_{axis} = {tuple(stroke)} um")
        speed = np.max(np.abs(np.diff(col))) / dt
        _within(kind, f"{axis} as sampled", speed, "a speed [um/s] of", limits.max_speed, "max_speed", hint)
        accel = np.max(np.abs(np.diff(col, 2))) / dt ** 2 if len(col) > 2 else 0.0
        _within(kind, f"{axis} as sampled", accel, "an acceleration [um/s^2] of", limits.max_accel, "max_accel", hint)


def _grid(moving: float, rest: float, sample_time: float):
    """Sample times of rest + moving + rest, and the moving part's time from 0 at each sample."""
    n = check_samples(round((moving + 2 * rest) / sample_time) + 1, "the scan")
    t = np.arange(n) * sample_time
    return t, np.clip(t - rest, 0.0, moving)


# ---- raster ----

def _raster_timing(spec: RasterSpec, limits: ScanLimits):
    """Scan speed v, turn-around time tau and the length of each straight part (time t_lin)."""
    kind = "raster"
    _positive(kind, line_rate=spec.line_rate, bandwidth=spec.bandwidth, rest=spec.rest, sample_time=spec.sample_time)
    if not isinstance(spec.lines, int) or spec.lines < 2:
        raise ValueError(f"raster: lines = {spec.lines!r} must be an integer >= 2")
    if spec.slow_axis not in ("step", "ramp"):
        raise ValueError(f"raster: slow_axis = {spec.slow_axis!r} must be 'step' or 'ramp'")
    _range_in_stroke(kind, "x_range", spec.x_range, limits.stroke_x, "stroke_x")
    _range_in_stroke(kind, "y_range", spec.y_range, limits.stroke_y, "stroke_y")
    period, tau = 1.0 / spec.line_rate, 0.5 / spec.bandwidth
    if tau > period / 2:
        raise ValueError(f"raster: bandwidth = {spec.bandwidth:g} Hz is below line_rate = {spec.line_rate:g} Hz: "
                         "a line needs two turn-arounds of half a period each")
    length = spec.x_range[1] - spec.x_range[0]
    v = length / (period / 2 - tau * (1 - 2 / math.pi))
    hint = "lower line_rate or shorten x_range"
    _within(kind, f"line_rate = {spec.line_rate:g} Hz", v, "an x speed [um/s] of", limits.max_speed, "max_speed", hint)
    _within(kind, f"bandwidth = {spec.bandwidth:g} Hz", v * math.pi / tau, "an x acceleration [um/s^2] of", limits.max_accel, "max_accel",
            "lower bandwidth or line_rate")
    return v, tau, period / 2 - tau


def _raster_x(s: np.ndarray, spec: RasterSpec, v: float, tau: float, t_lin: float) -> np.ndarray:
    """x at moving time s: start ramp, lines of (trace, turn, retrace, turn), end ramp."""
    x0, x1 = spec.x_range
    ts = 2 * tau / math.pi                              # the ramps reach speed v after v ts / 2 = v tau / pi
    xa, xb = x0 + v * tau / math.pi, x1 - v * tau / math.pi
    period = 2 * (t_lin + tau)
    middle = spec.lines * period - tau                  # from the end of the start ramp to the end ramp
    x = np.empty_like(s)
    ramp_in = s < ts
    x[ramp_in] = x0 + v / 2 * (s[ramp_in] - ts / math.pi * np.sin(math.pi * s[ramp_in] / ts))
    ramp_out = s >= ts + middle
    r = s[ramp_out] - ts - middle
    x[ramp_out] = xa - v / 2 * (r + ts / math.pi * np.sin(math.pi * r / ts))
    mid = ~ramp_in & ~ramp_out
    p = np.mod(s[mid] - ts, period)
    parts = [p < t_lin, (p >= t_lin) & (p < t_lin + tau), (p >= t_lin + tau) & (p < 2 * t_lin + tau)]
    xm = np.empty_like(p)
    xm[parts[0]] = xa + v * p[parts[0]]
    q = p[parts[1]] - t_lin
    xm[parts[1]] = xb + v * tau / math.pi * np.sin(math.pi * q / tau)
    xm[parts[2]] = xb - v * (p[parts[2]] - t_lin - tau)
    rest_ = ~(parts[0] | parts[1] | parts[2])
    q = p[rest_] - 2 * t_lin - tau
    xm[rest_] = xa - v * tau / math.pi * np.sin(math.pi * q / tau)
    x[mid] = xm
    return x


def _raster_y(s: np.ndarray, spec: RasterSpec, tau: float, t_lin: float) -> np.ndarray:
    y0, y1 = spec.y_range
    ts = 2 * tau / math.pi
    period = 2 * (t_lin + tau)
    if spec.slow_axis == "ramp":                        # constant speed w, quarter-sine ramps with x's
        total = spec.lines * period - tau + ts
        w = (y1 - y0) / total
        middle = spec.lines * period - tau
        y = np.where(s < ts, w / 2 * (s - ts / math.pi * np.sin(math.pi * s / ts)), w * (s - ts / 2))
        r = s - ts - middle
        end = r > 0
        y[end] = w * (middle + ts / 2) + w / 2 * (r[end] + ts / math.pi * np.sin(math.pi * r[end] / ts))
        return y0 + y
    pitch = (y1 - y0) / (spec.lines - 1)                # steps during the turn-arounds at x_range[0]
    q = s - ts - (2 * t_lin + tau)                      # time since the first such turn-around began
    k = np.clip(np.floor(q / period), 0, spec.lines - 2)
    frac = np.clip((q - k * period) / tau, 0.0, 1.0)
    step = frac - np.sin(2 * math.pi * frac) / (2 * math.pi)   # zero speed and acceleration at both ends
    return y0 + pitch * (k + step)


def raster(spec: RasterSpec = RasterSpec(), limits: ScanLimits = ScanLimits()):
    """(t, xy) of a raster scan; see the module's docstring."""
    v, tau, t_lin = _raster_timing(spec, limits)
    pitch_speed = 2 * (spec.y_range[1] - spec.y_range[0]) / (spec.lines - 1) / tau
    if spec.slow_axis == "step":
        _within("raster", f"lines = {spec.lines}", pitch_speed, "a y speed [um/s] of", limits.max_speed, "max_speed",
                "more lines or a lower bandwidth")
    moving = spec.lines * 2 * (t_lin + tau) - tau + 4 * tau / math.pi
    t, s = _grid(moving, spec.rest, spec.sample_time)
    xy = np.column_stack([_raster_x(s, spec, v, tau, t_lin), _raster_y(s, spec, tau, t_lin)])
    xy[s <= 0] = (spec.x_range[0], spec.y_range[0])                   # exactly at rest at the ends
    xy[s >= moving] = (spec.x_range[0], spec.y_range[1])
    check_limits("raster", t, xy, limits)
    return t, xy


def raster_lines(spec: RasterSpec = RasterSpec()) -> np.ndarray:
    """Start times of the lines' traces [s] (at x_range[0] + the turn-around's reach, moving at full speed) in
    raster()'s samples; scan()'s are later by its approach where the raster does not start at rest_position."""
    v, tau, t_lin = _raster_timing(spec, ScanLimits(stroke_x=spec.x_range, stroke_y=spec.y_range,
                                                    max_speed=math.inf, max_accel=math.inf))
    return spec.rest + 2 * tau / math.pi + np.arange(spec.lines) * 2 * (t_lin + tau)


# ---- Lissajous and spiral: a pattern at a warped time ----

def _warped(s: np.ndarray, pattern: float, ramp: float) -> np.ndarray:
    """Warped time of the pattern at moving time s (0 .. pattern + ramp): its rate rises from 0 to 1 over
    `ramp` as (1 - cos) / 2, stays 1, and falls back to 0 over the last `ramp`; it ends at `pattern`."""
    moving = pattern + ramp
    w = np.where(s < ramp, (s - ramp / math.pi * np.sin(math.pi * s / ramp)) / 2, s - ramp / 2)
    r = s - (moving - ramp)
    end = r > 0
    w[end] = pattern - ramp / 2 + (r[end] + ramp / math.pi * np.sin(math.pi * r[end] / ramp)) / 2
    return w


def lissajous(spec: LissajousSpec = LissajousSpec(), limits: ScanLimits = ScanLimits()):
    """(t, xy) of a Lissajous figure; see the module's docstring."""
    kind = "lissajous"
    _positive(kind, freq_x=spec.freq_x, freq_y=spec.freq_y, duration=spec.duration, ramp=spec.ramp,
              rest=spec.rest, sample_time=spec.sample_time)
    _range_in_stroke(kind, "x_range", spec.x_range, limits.stroke_x, "stroke_x")
    _range_in_stroke(kind, "y_range", spec.y_range, limits.stroke_y, "stroke_y")
    (cx, ax), (cy, ay) = [((lo + hi) / 2, (hi - lo) / 2) for lo, hi in (spec.x_range, spec.y_range)]
    for name, f, a in ((f"freq_x = {spec.freq_x:g} Hz", spec.freq_x, ax), (f"freq_y = {spec.freq_y:g} Hz", spec.freq_y, ay)):
        _within(kind, name, 2 * math.pi * f * a, "a speed [um/s] of", limits.max_speed, "max_speed", "lower it")
        _within(kind, name, (2 * math.pi * f) ** 2 * a, "an acceleration [um/s^2] of", limits.max_accel,
                "max_accel", "lower it")
    t, s = _grid(spec.duration + spec.ramp, spec.rest, spec.sample_time)
    w = _warped(s, spec.duration, spec.ramp)
    xy = np.column_stack([cx + ax * np.sin(2 * math.pi * spec.freq_x * w),
                          cy + ay * np.sin(2 * math.pi * spec.freq_y * w + spec.phase)])
    check_limits(kind, t, xy, limits, "lower freq_x / freq_y or lengthen ramp")
    return t, xy


def spiral(spec: SpiralSpec = SpiralSpec(), limits: ScanLimits = ScanLimits()):
    """(t, xy) of an Archimedean spiral; see the module's docstring."""
    kind = "spiral"
    _positive(kind, revolutions=spec.revolutions, rate=spec.rate, radius=spec.radius, ramp=spec.ramp,
              rest=spec.rest, sample_time=spec.sample_time)
    cx, cy = spec.center
    _range_in_stroke(kind, "center/radius", (cx - spec.radius, cx + spec.radius), limits.stroke_x, "stroke_x")
    _range_in_stroke(kind, "center/radius", (cy - spec.radius, cy + spec.radius), limits.stroke_y, "stroke_y")
    omega = 2 * math.pi * spec.rate
    _within(kind, f"rate = {spec.rate:g} Hz", omega * spec.radius, "a speed [um/s] of", limits.max_speed, "max_speed",
            "lower rate or radius")
    _within(kind, f"rate = {spec.rate:g} Hz", omega ** 2 * spec.radius, "an acceleration [um/s^2] of", limits.max_accel,
            "max_accel", "lower rate or radius")
    pattern = spec.revolutions / spec.rate
    t, s = _grid(pattern + spec.ramp, spec.rest, spec.sample_time)
    w = _warped(s, pattern, spec.ramp)
    r, theta = spec.radius * w / pattern, omega * w
    xy = np.column_stack([cx + r * np.cos(theta), cy + r * np.sin(theta)])
    check_limits(kind, t, xy, limits, "lower rate or radius, or lengthen ramp")
    return t, xy


# ---- 2-D random NURBS ----

def random_nurbs_2d(spec: Nurbs2DSpec = Nurbs2DSpec(), limits: ScanLimits = ScanLimits()):
    """(t, xy): a seeded random NURBS trajectory in the plane; see the module's docstring."""
    kind = "nurbs"
    _positive(kind, duration=spec.duration, sample_time=spec.sample_time, max_speed=spec.max_speed,
              cutoff=spec.cutoff, std=spec.std)
    _range_in_stroke(kind, "x_range", spec.x_range, limits.stroke_x, "stroke_x")
    _range_in_stroke(kind, "y_range", spec.y_range, limits.stroke_y, "stroke_y")
    _within(kind, f"max_speed = {spec.max_speed:g} um/s", spec.max_speed, "a speed [um/s] of", limits.max_speed, "max_speed", "lower it")
    moving = spec.duration - 2 * spec.rest
    if moving <= 0:
        raise ValueError(f"nurbs: duration = {spec.duration} s leaves no time to move after rest = {spec.rest} s "
                         "at each end")
    rng = np.random.default_rng(spec.seed)
    ts = [0.0]
    while ts[-1] < moving or len(ts) < 6:
        ts.append(ts[-1] + rng.uniform(spec.dt_min, spec.dt_max))
    ts = np.array(ts) * (moving / ts[-1])
    pts = rng.normal(spec.mean, spec.std, (len(ts), 2))
    pts[:2] = pts[-2:] = pts.min(axis=0)                 # rest at the bottom corner at both ends
    weights = rng.uniform(0.5, 1.5, len(ts))
    curve = _nurbs_curve(np.column_stack([ts, pts]), weights, 20 * len(ts) + 1000)
    t = np.arange(check_samples(round(spec.duration / spec.sample_time), "the scan")) * spec.sample_time
    xy = np.column_stack([rest_shaped(curve[:, 0], curve[:, 1 + j], spec, *rng_)
                          for j, rng_ in enumerate((spec.x_range, spec.y_range))])
    check_limits(kind, t, xy, limits)
    return t, xy


SCANS = {"raster": (RasterSpec, raster), "lissajous": (LissajousSpec, lissajous), "spiral": (SpiralSpec, spiral),
         "nurbs": (Nurbs2DSpec, random_nurbs_2d)}


def scan(kind: str, limits: ScanLimits | None = None, origin: tuple = (0.0, 0.0), **params):
    """(t, xy) of the scan `kind` (raster, lissajous, spiral, nurbs) with its spec's fields as keywords,
    starting at rest at `origin` (where the stage rests before a run: by default 0 um on each axis, the
    reset state of the bundled stages): a scan whose pattern starts elsewhere (a Lissajous on its centre
    line, a spiral at its centre, a raster or NURBS whose ranges do not start there) first moves there
    (approach()). ValueError names an unknown kind or parameter."""
    if kind not in SCANS:
        raise ValueError(f"scan kind {kind!r}: expected one of {', '.join(SCANS)}")
    spec_cls, fn = SCANS[kind]
    known = {f.name for f in fields(spec_cls)}
    unknown = sorted(set(params) - known)
    if unknown:
        raise ValueError(f"{kind}: unknown parameter {unknown[0]!r} (known: {', '.join(sorted(known))})")
    spec, limits = spec_cls(**params), limits or ScanLimits()
    return approach(kind, *fn(spec, limits), origin, spec.rest, limits)


APPROACH_SHARE = 0.25      # an approach uses at most this share of the stage's speed and acceleration limits


def approach(kind: str, t: np.ndarray, xy: np.ndarray, origin: tuple, rest: float, limits: ScanLimits):
    """(t, xy) with a move from rest at `origin` to xy's first point put before it (nothing when it starts
    there): `rest` at the origin, then a minimum-jerk move (10 s^3 - 15 s^4 + 6 s^5: velocity and
    acceleration 0 at both ends, peaks 1.875 D / T and 5.77 D / T^2) lasting what APPROACH_SHARE of the
    limits allows, at least 20 ms."""
    dist = float(np.max(np.abs(xy[0] - np.asarray(origin, float))))
    if dist < 1e-9:
        return t, xy
    for j, axis in enumerate("xy"):
        stroke = getattr(limits, f"stroke_{axis}")
        if not stroke[0] <= origin[j] <= stroke[1]:
            raise ValueError(f"{kind}: the stage's rest position {axis} = {origin[j]:g} um, where the scan starts, is "
                             f"outside stroke_{axis} = {tuple(stroke)} um: give the stage's own (rest_position)")
    dt = float(t[1] - t[0])
    duration = max(0.02, 1.875 * dist / (APPROACH_SHARE * limits.max_speed),
                   math.sqrt(5.7735 * dist / (APPROACH_SHARE * limits.max_accel)))
    n_rest, n_move = max(1, int(round(rest / dt))), int(math.ceil(duration / dt))
    s = np.arange(1, n_move + 1) / n_move
    shape = minimum_jerk_shape(s)
    start = np.asarray(origin, float)
    lead = np.vstack([np.tile(start, (n_rest, 1)), start + np.outer(shape, xy[0] - start)])
    out = np.vstack([lead, xy[1:]])
    t_out = np.arange(len(out)) * dt
    check_limits(kind, t_out, out, limits, "the approach from the stage's rest position to the scan's start")
    return t_out, out
