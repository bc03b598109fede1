"""Periodic tasks of one axis: sine, rounded triangle, sawtooth scan line, multisine and chirp (issue 26).

`wave(kind, params, sample_time)` returns a Wave: the sample times, the desired x [um] and, for a scan line
(triangle, sawtooth), the mask of its scan window; `params` are the keys of a scenario's `trajectory.wave`
table (the fields of the kind's spec below). `check(kind, params)` makes the same checks without sampling
(what a scenario's parse runs). A bad parameter is a WaveError naming it (its `param`).

Every task starts and ends at rest where the stage rests (`rest_position`, default 0 um):
  rest | approach | wave (speed-up ramp, full rate, slow-down ramp) | approach back | rest
- The wave itself runs on a warped time whose rate rises from 0 to 1 over `ramp` as (1 - cos) / 2 and
  falls back to 0 over the last `ramp` (default one period of its lowest frequency): it leaves and
  reaches its end points at rest, position, velocity and acceleration continuous. `periods` (or
  `duration`, its own time periods / frequency [s]) counts its cycles, the slowed ones included; the
  moving time is duration + ramp.
- A wave that does not start (or end) at the rest position gets a minimum-jerk move there (10 s^3 - 15
  s^4 + 6 s^5: velocity and acceleration 0 at both ends, peak speed 1.875 D / T) at `approach_speed`
  [um/s], lasting at least 20 ms. With `approach = false` such a wave is refused: the message names the
  step the stage would make.
- `amplitude` is half the wave's peak-to-peak [um], `offset` its centre (default: its lowest point at the
  rest position, so that sine, triangle and sawtooth start there and need no approach).

The kinds (units Hz, s, um, rad):
- sine: offset - amplitude cos(2 pi frequency w + phase); phase 0 starts at its lowest point.
- triangle: lines at constant speed between rounded turn-arounds, from its lowest point. Each turn-around
  lasts `turnaround` [s] (default a tenth of the period; half a period makes it a sine): its velocity is
  half a period of a cosine, so the acceleration is continuous and at most v pi / turnaround. Or
  `harmonics` = N: the triangle's Fourier series to its N-th odd harmonic (1, 3, ..., 2N - 1).
- sawtooth: a scan line: a linear ramp up for (1 - retrace) of the period, then a smooth quick return in
  `retrace` of it (a quintic from the ramp's speed back to the ramp's speed, acceleration 0 at both ends;
  it overshoots the ramp at both ends, and amplitude / offset are of the whole wave), from its lowest point.
- multisine: the sum of a_k cos(2 pi f_k w + phi_k) over `frequencies` with `amplitudes` [um each] and
  `phases` [rad], or over `count` frequencies evenly spread over `band` = [low, high] [Hz] (default
  [10, 300], 30 of them); without amplitudes, equal ones scaled to `amplitude`; without phases,
  Schroeder's (phi_k = -pi k (k - 1) / count: a low crest factor). Its period is 1 / the frequencies'
  greatest common divisor (to 1 mHz): frequencies without one need `duration`.
- chirp: offset - amplitude cos(phi(w)), its frequency sweeping from `frequency_start` to `frequency_end`
  over `duration` (default 1 s), `sweep` = "linear" or "log" (exponential).

With `steady = true` the task is the wave's own periods alone, at the full rate from the first sample (no
ramps, no approach, no rest): a cycle of a periodic scan in its steady state, which a continuous run
(run.reset = false) repeats back to back, so that one iteration follows the last seamlessly. Its length must
be a whole number of samples; the first iteration starts from rest at full speed (its transient is scored).

The scan window of a triangle or sawtooth: the middle `window` share (default 0.8) of each linear part
(each line of a triangle; with harmonics, each half period), at the full rate: the samples the metrics'
e_rms_window and e_max_window count (reflearn.metrics), away from the turn-arounds and the ramps.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from fractions import Fraction
from typing import Callable

import numpy as np

from .signals import minimum_jerk_shape
from .trajectories import check_samples

KINDS = ("sine", "triangle", "sawtooth", "multisine", "chirp")
SCAN_LINES = ("triangle", "sawtooth")      # the kinds with a scan window
BIG = 1e6                                  # positions [um], speeds [um/s]: far beyond any stage
MIN_APPROACH = 0.02                        # the shortest approach move [s]
DEFAULT_PERIODS = 10


class WaveError(ValueError):
    """A bad wave parameter: `param` names it (a key of trajectory.wave), `message` says what is wrong."""

    def __init__(self, param: str, message: str):
        self.param, self.message = param, message
        super().__init__(f"{param}: {message}")


@dataclass(frozen=True)
class WaveSpec:
    """What every kind has (units um, s, um/s); None: the default the module's docstring gives."""
    amplitude: float = 10.0           # half the peak-to-peak [um]
    offset: float | None = None       # the centre [um]; None: the lowest point at rest_position
    periods: float | None = None      # cycles of the wave (default 10, unless duration)
    duration: float | None = None     # its own time [s], instead of periods
    ramp: float | None = None         # speed-up and slow-down time [s] (default one period of the lowest frequency)
    rest: float = 0.05                # at rest at each end [s]
    rest_position: float = 0.0        # where the stage rests [um]
    approach: bool = True             # move from and to the rest position; false: refuse a wave that starts elsewhere
    approach_speed: float = 1000.0    # peak speed of that move [um/s]
    steady: bool = False              # the periods alone at the full rate: no ramps, approach or rest


@dataclass(frozen=True)
class SineSpec(WaveSpec):
    frequency: float = 100.0
    phase: float = 0.0


@dataclass(frozen=True)
class TriangleSpec(WaveSpec):
    frequency: float = 20.0
    turnaround: float | None = None   # [s] (default a tenth of the period)
    harmonics: int | None = None      # odd harmonics of the Fourier series, instead of turnaround
    window: float = 0.8


@dataclass(frozen=True)
class SawtoothSpec(WaveSpec):
    frequency: float = 20.0
    retrace: float = 0.2              # share of the period of the quick return
    window: float = 0.8


@dataclass(frozen=True)
class MultisineSpec(WaveSpec):
    frequencies: tuple | None = None
    amplitudes: tuple | None = None
    phases: tuple | None = None
    band: tuple | None = None         # default (10, 300) when frequencies are not given
    count: int | None = None          # default 30 with a band


@dataclass(frozen=True)
class ChirpSpec(WaveSpec):
    frequency_start: float = 10.0
    frequency_end: float = 500.0
    sweep: str = "linear"


SPECS = {"sine": SineSpec, "triangle": TriangleSpec, "sawtooth": SawtoothSpec, "multisine": MultisineSpec,
         "chirp": ChirpSpec}

# each parameter's check: (low, high, low included, integer); None for the ones checked otherwise
_NUMBERS = {"amplitude": (0, BIG, False, False), "offset": (-BIG, BIG, True, False),
            "periods": (0, BIG, False, False), "duration": (0, 1000, False, False), "ramp": (0, 1000, False, False),
            "rest": (0, 100, True, False), "rest_position": (-BIG, BIG, True, False),
            "approach_speed": (0, BIG, False, False), "frequency": (0, 1e5, False, False),
            "phase": (-BIG, BIG, True, False), "turnaround": (0, 1000, False, False),
            "harmonics": (1, 1000, True, True), "window": (0, 1, False, False), "retrace": (0, 0.9, False, False),
            "count": (2, 10_000, True, True), "frequency_start": (0, 1e5, False, False),
            "frequency_end": (0, 1e5, False, False)}


def _number(name: str, value, low: float, high: float, closed: bool, integer: bool):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (integer and not isinstance(value, int)):
        raise WaveError(name, f"expected {'an integer' if integer else 'a number'}, got {value!r}")
    if not (math.isfinite(value) and (low <= value if closed else low < value) and value <= high):
        raise WaveError(name, f"{value!r} is outside {'[' if closed else '('}{low:g}, {high:g}]")
    return value


def _numbers(name: str, value, low: float = -BIG, positive: bool = False) -> tuple:
    if not isinstance(value, (list, tuple)) or not value:
        raise WaveError(name, f"expected a list of numbers, got {value!r}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < low \
                or (positive and v <= 0) or abs(v) > BIG:
            raise WaveError(name, f"expected {'positive ' if positive else ''}finite numbers, got {v!r}")
    return tuple(float(v) for v in value)


def spec(kind: str, params: dict) -> WaveSpec:
    """The kind's spec from `params` (trajectory.wave), each value checked: a WaveError names the parameter."""
    if kind not in SPECS:
        raise WaveError("kind", f"{kind!r}: expected one of {', '.join(KINDS)}")
    cls = SPECS[kind]
    known = [f.name for f in fields(cls)]
    values = {}
    for name, value in params.items():
        if name not in known:
            raise WaveError(name, f"unknown parameter of a {kind} (expected one of: {', '.join(known)})")
        if name in _NUMBERS:
            values[name] = _number(name, value, *_NUMBERS[name])
        elif name in ("approach", "steady"):
            if not isinstance(value, bool):
                raise WaveError(name, f"expected true or false, got {value!r}")
            values[name] = value
        elif name == "sweep":
            if value not in ("linear", "log"):
                raise WaveError(name, f"expected 'linear' or 'log', got {value!r}")
            values[name] = value
        elif name == "band":
            band = _numbers(name, value, positive=True)
            if len(band) != 2 or not band[0] < band[1]:
                raise WaveError(name, f"expected [low, high] [Hz] with 0 < low < high, got {value!r}")
            values[name] = band
        else:               # frequencies, amplitudes, phases
            values[name] = _numbers(name, value, low=0 if name == "amplitudes" else -BIG,
                                    positive=name == "frequencies")
    if "periods" in values and "duration" in values:
        raise WaveError("periods", "give periods or duration, not both")
    return cls(**values)


@dataclass(frozen=True)
class Pattern:
    """A checked wave before sampling: x(w) at warped time w in [0, length], its scan window (or None)."""
    kind: str
    length: float                       # the wave's own time [s]
    low_frequency: float                # its lowest frequency [Hz]: one period of it is the default ramp
    shape: Callable                     # w (array) -> x [um]
    window: Callable | None             # w (array) -> bool: in the scan window
    top_frequency: tuple                # (the highest frequency [Hz] in it, the parameter that sets it)
    spec: WaveSpec

    @property
    def ramp(self) -> float:
        """Speed-up and slow-down time [s]."""
        return 1 / self.low_frequency if self.spec.ramp is None else float(self.spec.ramp)

    @property
    def start(self) -> float:
        return float(self.shape(np.zeros(1))[0])

    @property
    def end(self) -> float:
        return float(self.shape(np.full(1, self.length))[0])


def _length(s: WaveSpec, period: float | None, kind: str) -> float:
    """The wave's own time: duration, or periods x period."""
    if s.duration is not None:
        return float(s.duration)
    if period is None:
        raise WaveError("duration", f"required: the {kind}'s frequencies have no common period (to 1 mHz)")
    return (s.periods or DEFAULT_PERIODS) * period


def _centred(s: WaveSpec, unit: Callable, half: float) -> Callable:
    """x(w) = offset + half * unit(w) (unit within [-1, 1]); offset by default half above the rest position."""
    offset = s.rest_position + half if s.offset is None else s.offset
    return lambda w: offset + half * unit(w)


def _lines(period: float, line: float, share: float) -> Callable:
    """The scan window of a triangle (phase 0 at its lowest point): the middle `share` of each line of
    length `line` [s], the lines centred at a quarter and three quarters of the period."""
    half = share * line / 2
    return lambda w: np.minimum(np.abs(np.mod(w, period) - period / 4),
                                np.abs(np.mod(w, period) - 3 * period / 4)) <= half + 1e-12


def _sine(s: SineSpec) -> Pattern:
    f, phase = s.frequency, s.phase
    unit = lambda w: -np.cos(2 * np.pi * f * w + phase)
    return Pattern("sine", _length(s, 1 / f, "sine"), f, _centred(s, unit, s.amplitude), None,
                   (f, "frequency"), s)


def _triangle(s: TriangleSpec) -> Pattern:
    T = 1 / s.frequency
    if s.harmonics is not None:
        if s.turnaround is not None:
            raise WaveError("harmonics", "give turnaround or harmonics, not both")
        k = 2 * np.arange(s.harmonics) + 1.0
        unit = lambda w: -np.cos(2 * np.pi * s.frequency * np.multiply.outer(w, k)) @ (1 / k ** 2) / np.sum(1 / k ** 2)
        return Pattern("triangle", _length(s, T, "triangle"), s.frequency, _centred(s, unit, s.amplitude),
                       _lines(T, T / 2, s.window), (s.frequency * k[-1], "harmonics"), s)
    tau = 0.1 * T if s.turnaround is None else s.turnaround
    if tau > T / 2 * (1 + 1e-12):
        raise WaveError("turnaround", f"{tau:g} s is longer than half the period ({T / 2:g} s at "
                        f"{s.frequency:g} Hz): a line needs two turn-arounds")
    line = T / 2 - tau
    H = (line + 2 * tau / np.pi) / 2             # half the extent at unit speed

    def unit(w):
        q = np.mod(w, T)
        q = np.minimum(q, T - q)                 # the retrace mirrors the trace
        u = np.where(q < tau / 2, -H + tau / np.pi * (1 - np.cos(np.pi * q / tau)), -H + tau / np.pi + q - tau / 2)
        top = q > T / 2 - tau / 2
        u[top] = H - tau / np.pi * (1 - np.cos(np.pi * (T / 2 - q[top]) / tau))
        return u / H
    return Pattern("triangle", _length(s, T, "triangle"), s.frequency, _centred(s, unit, s.amplitude),
                   _lines(T, line, s.window), (max(s.frequency, 1 / (2 * tau)), "turnaround"), s)


def _sawtooth(s: SawtoothSpec) -> Pattern:
    T = 1 / s.frequency
    up, back = (1 - s.retrace) * T, s.retrace * T
    quintic = lambda r: back * r - T * (10 * r ** 3 - 15 * r ** 4 + 6 * r ** 5)     # the return, at unit speed
    root = math.sqrt(1 - 4 * math.sqrt(s.retrace / 30))      # its extremes: back = 30 T r^2 (1 - r)^2
    r_top, r_low = (1 - root) / 2, (1 + root) / 2
    top, low = up + quintic(r_top), up + quintic(r_low)
    zero = up + r_low * back                     # the lowest point: the wave's phase 0

    def unit(w):
        p = np.mod(w + zero, T)
        u = np.where(p < up, p, up + quintic(np.clip((p - up) / back, 0, 1)))
        return 2 * (u - low) / (top - low) - 1
    half = s.window * up / 2
    window = lambda w: np.abs(np.mod(w + zero, T) - up / 2) <= half + 1e-12
    return Pattern("sawtooth", _length(s, T, "sawtooth"), s.frequency, _centred(s, unit, s.amplitude), window,
                   (s.frequency / s.retrace, "retrace"), s)


def _fundamental(freqs: tuple) -> float | None:
    """The frequencies' greatest common divisor [Hz] to 1 mHz, None where they have none."""
    fr = [Fraction(f).limit_denominator(1000) for f in freqs]
    if any(abs(float(a) - f) > 1e-9 * f for a, f in zip(fr, freqs)):
        return None
    g = fr[0]
    for a in fr[1:]:
        g = Fraction(math.gcd(g.numerator * a.denominator, a.numerator * g.denominator), g.denominator * a.denominator)
    return float(g) if g > 0 else None


def _cosines(w: np.ndarray, freqs: np.ndarray, phases: np.ndarray, amps: np.ndarray) -> np.ndarray:
    """sum_k amps_k cos(2 pi freqs_k w + phases_k), in blocks of samples (a long run of many tones)."""
    w = np.asarray(w, float)
    out = np.empty(w.shape)
    flat, res = w.ravel(), out.ravel()
    block = max(1, 2 ** 22 // max(len(freqs), 1))
    for i in range(0, len(flat), block):
        res[i:i + block] = np.cos(2 * np.pi * np.multiply.outer(flat[i:i + block], freqs) + phases) @ amps
    return out


def _multisine(s: MultisineSpec) -> Pattern:
    if s.frequencies is not None:
        if s.band is not None or s.count is not None:
            raise WaveError("band" if s.band is not None else "count", "give frequencies, or band and count, not both")
        freqs, which = np.array(s.frequencies), "frequencies"
    else:
        for name in ("amplitudes", "phases"):
            if getattr(s, name) is not None:
                raise WaveError(name, "needs frequencies (a band has equal amplitudes and Schroeder phases)")
        lo, hi = s.band or (10.0, 300.0)
        freqs, which = np.linspace(lo, hi, s.count or 30), "band"
    n = len(freqs)
    for name in ("amplitudes", "phases"):
        if getattr(s, name) is not None and len(getattr(s, name)) != n:
            raise WaveError(name, f"{len(getattr(s, name))} values for {n} frequencies")
    k = np.arange(1, n + 1)
    phases = np.array(s.phases) if s.phases is not None else -np.pi * k * (k - 1) / n     # Schroeder's
    amps = np.array(s.amplitudes) if s.amplitudes is not None else np.ones(n)
    if not np.any(amps > 0):
        raise WaveError("amplitudes", "all zero")
    fund = _fundamental(tuple(float(f) for f in freqs))
    length = _length(s, None if fund is None else 1 / fund, "multisine")
    span = length if fund is None else min(length, 1 / fund)      # its extremes: over one period
    grid = np.linspace(0.0, span, int(min(4e6, max(4096, 64 * freqs.max() * span))))
    values = _cosines(grid, freqs, phases, amps)
    mid, half = (values.max() + values.min()) / 2, (values.max() - values.min()) / 2
    unit = lambda w: (_cosines(w, freqs, phases, amps) - mid) / half
    scale = half if s.amplitudes is not None else s.amplitude
    return Pattern("multisine", length, float(freqs.min()), _centred(s, unit, scale), None,
                   (float(freqs.max()), which), s)


def _chirp(s: ChirpSpec) -> Pattern:
    if s.periods is not None:
        raise WaveError("periods", "a chirp has no period: give its duration [s]")
    D, f0, f1 = (1.0 if s.duration is None else s.duration), s.frequency_start, s.frequency_end
    if s.sweep == "log" and f0 != f1:
        k = f1 / f0
        phi = lambda w: 2 * np.pi * f0 * D * (k ** (np.asarray(w) / D) - 1) / math.log(k)
    else:
        phi = lambda w: 2 * np.pi * (f0 * np.asarray(w) + (f1 - f0) * np.asarray(w) ** 2 / (2 * D))
    unit = lambda w: -np.cos(phi(w))
    return Pattern("chirp", D, min(f0, f1), _centred(s, unit, s.amplitude), None,
                   (max(f0, f1), "frequency_end" if f1 >= f0 else "frequency_start"), s)


_BUILDERS = {"sine": _sine, "triangle": _triangle, "sawtooth": _sawtooth, "multisine": _multisine, "chirp": _chirp}


def check(kind: str, params: dict) -> Pattern:
    """The checked wave of `kind` with `params` (trajectory.wave), not sampled: a WaveError names the
    parameter that is wrong, or `approach` where the approach is off and the wave would start or end with a
    step from or to the rest position."""
    s = spec(kind, params)
    if kind == "multisine" and "amplitude" in params and "amplitudes" in params:
        raise WaveError("amplitude", "give amplitude (the sum's, equal tones) or amplitudes (each tone's), not both")
    p = _BUILDERS[kind](s)
    if s.steady:
        _check_steady(kind, params, p)
    elif p.ramp > p.length * (1 + 1e-12):
        raise WaveError("ramp", f"{p.ramp:g} s is longer than the {kind} itself ({p.length:g} s): a shorter ramp, "
                        "or more periods")
    if not s.approach:
        for where, a, b in (("starts", s.rest_position, p.start), ("ends", p.end, s.rest_position)):
            if abs(b - a) > 1e-9:
                x = p.start if where == "starts" else p.end
                raise WaveError("approach", f"false, and the {kind} {where} at {x:.6g} um, not at the rest position "
                                f"{s.rest_position:g} um: the stage would step {b - a:+.6g} um (from {a:.6g} to "
                                f"{b:.6g} um); turn the approach on (the default), or move the wave (offset) or "
                                "the rest (rest_position)")
    return p


STEADY_UNUSED = ("ramp", "rest", "approach", "approach_speed")   # what a steady wave has none of


def _check_steady(kind: str, params: dict, p: Pattern) -> None:
    """A steady wave repeats: whole periods of a periodic kind, and none of the keys of the moves from and to rest."""
    given = [k for k in STEADY_UNUSED if k in params]
    if given:
        raise WaveError(given[0], "a steady wave has no ramps, approach or rest: leave it out, or steady = false")
    if kind == "chirp":
        raise WaveError("steady", "a chirp does not repeat: a steady wave is a sine, triangle, sawtooth or multisine")
    cycles = p.length * p.low_frequency
    if abs(cycles - round(cycles)) > 1e-9 * max(cycles, 1.0):
        raise WaveError("duration" if "duration" in params else "periods",
                        f"{cycles:.6g} periods of the {kind}: a steady wave is whole periods, so that it repeats")


@dataclass(frozen=True)
class Wave:
    """A sampled task: times [s], x [um], its scan window (triangle, sawtooth; None for the others) and
    the samples of the wave itself (between the approach moves)."""
    t: np.ndarray
    x: np.ndarray
    window: np.ndarray | None
    moving: slice


def _warped(s: np.ndarray, length: float, ramp: float) -> np.ndarray:
    """Warped time at moving time s in [0, length + ramp]: its rate rises from 0 to 1 over `ramp` as
    (1 - cos) / 2, stays 1, and falls back to 0 over the last `ramp`; it ends at `length`."""
    w = np.where(s < ramp, (s - ramp / np.pi * np.sin(np.pi * s / ramp)) / 2, s - ramp / 2)
    r = s - length
    end = r > 0
    w[end] = length - ramp / 2 + (r[end] + ramp / np.pi * np.sin(np.pi * r[end] / ramp)) / 2
    return w


def _move(a: float, b: float, speed: float, dt: float, leading: bool) -> np.ndarray:
    """A minimum-jerk move from a to b at a peak speed of at most `speed`, at least MIN_APPROACH long:
    the samples from a (leading) or up to b (not leading); none where a = b."""
    dist = b - a
    if abs(dist) < 1e-9:
        return np.empty(0)
    m = int(math.ceil(max(MIN_APPROACH, 1.875 * abs(dist) / speed) / dt))
    r = np.arange(m) / m if leading else np.arange(1, m + 1) / m
    return a + dist * minimum_jerk_shape(r)


def _samples(n: float, kind: str) -> int:
    """check_samples, as the WaveError of the parameters that set the length."""
    try:
        return check_samples(n, f"the {kind}")
    except ValueError as e:
        raise WaveError("periods", f"{e} (periods, duration, frequency)") from None


def wave(kind: str, params: dict, sample_time: float) -> Wave:
    """The task `kind` with `params` (trajectory.wave) on the grid of `sample_time` [s]; see the module's
    docstring. WaveError names a bad parameter."""
    p, dt = check(kind, params), float(sample_time)
    s = p.spec
    top, param = p.top_frequency
    if top >= 0.5 / dt:
        raise WaveError(param, f"puts {top:g} Hz into the {kind}, at or above the Nyquist frequency {0.5 / dt:g} Hz "
                        f"of the {dt:g} s sample time")
    if s.steady:
        return _steady(p, dt)
    moving = p.length + p.ramp
    n = _samples(math.ceil(moving / dt - 1e-9) + 1, kind)
    sm = np.minimum(np.arange(n) * dt, moving)
    w = _warped(sm, p.length, p.ramp)
    x = p.shape(w)
    lead = _move(s.rest_position, float(x[0]), s.approach_speed, dt, leading=True)
    tail = _move(float(x[-1]), s.rest_position, s.approach_speed, dt, leading=False)
    rest = np.full(max(1, int(round(s.rest / dt))), float(s.rest_position))
    xs = np.concatenate([rest, lead, x, tail, rest])
    start = len(rest) + len(lead)
    window = None
    if p.window is not None:
        window = np.zeros(len(xs), bool)
        window[start:start + n] = p.window(w) & (sm >= p.ramp - 1e-12) & (sm <= p.length + 1e-12)
    return Wave(np.arange(len(xs)) * dt, xs, window, slice(start, start + n))


def _steady(p: Pattern, dt: float) -> Wave:
    """The wave's periods on the sample grid, w = k dt for k < length / dt (a whole number of samples)."""
    n = _samples(round(p.length / dt), p.kind)
    if n < 2 or abs(n * dt - p.length) > 1e-9 * max(p.length, 1.0):
        raise WaveError("steady", f"the {p.kind}'s {p.length:g} s is not a whole number of {dt:g} s samples: "
                        "a steady wave repeats only on the sample grid (choose periods, duration or the frequency)")
    w = np.arange(n) * dt
    window = None if p.window is None else p.window(w)
    return Wave(w.copy(), p.shape(w), window, slice(0, n))


def scan_window(kind: str, params: dict, sample_time: float) -> np.ndarray | None:
    """The scan-window mask of a triangle or sawtooth task (wave(...).window); None for any other kind."""
    return wave(kind, params, sample_time).window if kind in SCAN_LINES else None
