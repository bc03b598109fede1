"""The DNN's inputs (NARX-style, 27 of them): (x, x', x'') at k, k+1, ..., k+LOOKAHEAD; a model
with a history (the tasks family's, dnn.family) has one more per lag l of it: x(k - l) - x(k).

Measured x (training): derivatives from a zero-phase low-pass (cut-off DERIVATIVE_CUTOFF)
and central differences, which keeps the 2 nm sensor noise out of them. Desired x_d
(generation): noise free, so plain central differences, which a causal generator
(fmus/DnnGenerator) can compute DESIRED_DELAY samples late."""
from __future__ import annotations

import numpy as np

from ..signals import zero_phase_lowpass

LOOKAHEAD = 8
DERIVATIVE_CUTOFF = 300.0  # Hz
DESIRED_DELAY = LOOKAHEAD + 1
N_BASE_FEATURES = 3 * (LOOKAHEAD + 1)     # without a history


def _stack_lookahead(base: np.ndarray, n: int) -> np.ndarray:
    """(N, 3 (LOOKAHEAD+1)) from rows of `base`: [x(k), x'(k), x''(k), x(k+1), ...]; base has
    at least n + LOOKAHEAD rows, or indices past its end are held at the last row."""
    idx = np.minimum(np.arange(n)[:, None] + np.arange(LOOKAHEAD + 1)[None, :], len(base) - 1)
    return base[idx].reshape(n, 3 * (LOOKAHEAD + 1))


def history_columns(x: np.ndarray, history=()) -> np.ndarray:
    """(N, len(history)): x(k - l) - x(k) for each lag l [samples] of `history`, x(j < 0) = x(0) (the
    stage at rest before the trajectory, as desired_base holds it)."""
    x = np.asarray(x, float)
    idx = np.maximum(np.arange(len(x))[:, None] - np.asarray(history, int)[None, :], 0)
    return x[idx] - x[:, None]


def features(x: np.ndarray, sample_time: float, cutoff: float = DERIVATIVE_CUTOFF, history=()) -> np.ndarray:
    """(N, 27 + len(history)): x, x', x'' at k..k+8 (units um, um/s, um/s^2), last samples held at the
    end, then history_columns; the derivatives of x low-passed at `cutoff` [Hz]."""
    x = np.asarray(x, float)
    xf = zero_phase_lowpass(x, cutoff, sample_time)
    d1 = np.gradient(xf, sample_time)
    d2 = np.gradient(d1, sample_time)
    return np.hstack([_stack_lookahead(np.column_stack([x, d1, d2]), len(x)), history_columns(x, history)])


def desired_base(x_d: np.ndarray, sample_time: float) -> np.ndarray:
    """(N + LOOKAHEAD, 3): x_d, x_d', x_d'' with x_d held before the start and after the end,
    derivatives by central differences; rows k..k+LOOKAHEAD of it are sample k's features."""
    x_d = np.asarray(x_d, float)
    xe = np.concatenate([x_d[:1], x_d, np.repeat(x_d[-1:], LOOKAHEAD + 1)])
    d1 = (xe[2:] - xe[:-2]) / (2 * sample_time)
    d2 = (xe[2:] - 2 * xe[1:-1] + xe[:-2]) / sample_time ** 2
    return np.column_stack([xe[1:-1], d1, d2])


def lookahead_rows(base: np.ndarray, start: int, stop: int) -> np.ndarray:
    """(stop - start, 27): the features of samples start..stop-1 from desired_base's rows, so that
    a long trajectory's features can be made a block at a time."""
    return _stack_lookahead(base[start:stop + LOOKAHEAD], stop - start)


def desired_features(x_d: np.ndarray, sample_time: float, history=()) -> np.ndarray:
    """(N, 27 + len(history)): the features of a desired trajectory, laid out as features()."""
    return np.hstack([lookahead_rows(desired_base(x_d, sample_time), 0, len(x_d)), history_columns(x_d, history)])


def feature_names(history=()) -> list[str]:
    return [f"{s}(k+{i})" for i in range(LOOKAHEAD + 1) for s in ("x", "dx", "ddx")] + \
        [f"x(k-{lag})-x(k)" for lag in history]


def feature_units(history=()) -> list[str]:
    return ["um", "um/s", "um/s2"] * (LOOKAHEAD + 1) + ["um"] * len(history)
