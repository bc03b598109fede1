"""The DNN's training family for the tasks stage users run ([dnn] family = "tasks"): each training run is a
random sequence of the task kinds of reflearn.waves (sines, rounded triangles, multisines, chirps), each
at rest at both ends, over the stage's stroke and up to a band.

The paper's family (family = "nurbs", the default: Eq. 9's random NURBS with a 20 Hz band) leaves a DNN that
knows nothing above that band: on sines and triangles at 100-300 Hz its first trial is within 1-22 % of the
PID's error (docs/tasks.md). The draws below are what a stage user's tasks span: frequencies log-uniform
from 2 Hz to the band (a triangle's fundamental up to a third of it, so that its harmonics stay near the
band), amplitudes log-uniform from 0.5 um to half the stroke, capped at the family's peak speed, centred
anywhere in the stroke."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..waves import WaveError, wave

KINDS = ("sine", "triangle", "multisine", "chirp")
MIN_FREQUENCY = 2.0          # [Hz]
MIN_AMPLITUDE = 0.5          # [um]
BAND_PER_BANDWIDTH = 3.0     # the default band: 3x the loop's identified -3 dB bandwidth
# Where the measured x is smoothed for the training features' derivatives (dnn.features; the paper's
# family: 300 Hz). A desired trajectory's derivatives are not smoothed, so the features a wide band's
# DNN was fitted on must not be either: at 300 Hz the 300 Hz sine's first trial was 6.0 um, at 2 kHz
# 0.39 um (the 2 nm sensor noise is still far below the signal's x'' there).
DERIVATIVE_CUTOFF = 2000.0   # [Hz]
# The family's DNN also sees where x was 0.5 to 50 ms ago (dnn.features.history_columns): the stage's hysteresis
# depends on the path to x(k), which the 0.9 ms of x, x', x'' ahead do not hold. Measured on the nominal
# PiezoStage's task table (first trial, nm, against the linear inverse): without the history the DNN lost to
# the linear inverse on 5 of 15 rows (100 Hz sine 474 against 198, 100 Hz triangle 840 against 231); with
# lags of 1, 3, 10, 30 ms it won on every row, with 0.5-50 ms (below) on every row by more (100 Hz sine 113,
# 100 Hz triangle 112 nm). Chosen among the three on the nominal rows (the prototype's runs showed the held-out
# rows as well, within 10 % for all three); the Ki = 3000 stage was not looked at. It costs on the held-out
# 0-60 um, 150 Hz sine (1360 against 651 nm without it; docs/tasks.md).
HISTORY = (0.5e-3, 1e-3, 2e-3, 5e-3, 10e-3, 20e-3, 50e-3)    # [s]


def history_lags(sample_time: float) -> tuple[int, ...]:
    """HISTORY in samples of `sample_time` (at least 1, each once)."""
    return tuple(sorted({max(1, round(h / sample_time)) for h in HISTORY}))


@dataclass(frozen=True)
class Family:
    """The resolved family: band [Hz], stroke (low, high) [um], peak speed [um/s], rest position [um], and
    what its DNN is trained with: the derivatives' cut-off and the history."""
    band: float
    stroke: tuple
    speed: float
    rest: float = 0.0
    derivative_cutoff: float = DERIVATIVE_CUTOFF
    history: tuple = ()          # the features' lags [samples] (history_lags of the plant's step)

    def as_key(self) -> dict:
        return {"kind": "tasks", "band_hz": round(self.band, 6), "stroke_um": [float(v) for v in self.stroke],
                "speed_um_s": round(self.speed, 6), "rest_um": self.rest,
                "derivative_cutoff_hz": self.derivative_cutoff, "history_samples": list(self.history)}


def default_speed(band: float, stroke: tuple) -> float:
    """A sine over an eighth of the stroke at the band's top frequency: the speed the family reaches."""
    return 2 * math.pi * band * (stroke[1] - stroke[0]) / 8


def _segment(fam: Family, rng: np.random.Generator, sample_time: float) -> np.ndarray:
    kind = KINDS[int(rng.integers(len(KINDS)))]
    low, high = fam.stroke
    f = math.exp(rng.uniform(math.log(MIN_FREQUENCY), math.log(fam.band)))
    if kind == "triangle":
        f = min(f, fam.band / 3)
    a = math.exp(rng.uniform(math.log(MIN_AMPLITUDE), math.log((high - low) / 2)))
    a = min(a, fam.speed / (2 * math.pi * f))
    p = {"amplitude": a, "offset": rng.uniform(low + a, high - a), "rest": 0.01, "rest_position": fam.rest,
         "approach_speed": min(fam.speed, 2000.0)}
    if kind in ("sine", "triangle"):
        p.update(frequency=f, periods=max(2, int(0.15 * f)))
    elif kind == "multisine":
        top = max(f, 20.0)
        p.update(band=[max(1.0, top / 30), top], count=int(rng.integers(5, 30)), periods=2)
    else:
        p.update(frequency_start=1.0, frequency_end=f, duration=float(rng.uniform(0.1, 0.3)))
    return wave(kind, p, sample_time).x


def family_trajectory(fam: Family, seed: int, duration: float, sample_time: float) -> tuple[np.ndarray, np.ndarray]:
    """(t, x) of training run `seed`: random task segments back to back, cut to `duration` (at rest between
    segments, so the cut may fall inside the last one)."""
    rng = np.random.default_rng(int(seed))
    n = int(round(duration / sample_time))
    parts, have = [], 0
    for _ in range(10_000):
        if have >= n:
            break
        try:
            x = _segment(fam, rng, sample_time)
        except WaveError:        # a draw the wave refuses (e.g. above Nyquist at a slow sample time)
            continue
        parts.append(x)
        have += len(x)
    x = np.concatenate(parts)[:n] if parts else np.full(n, fam.rest)
    return np.arange(n) * sample_time, x
