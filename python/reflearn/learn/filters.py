"""Signal helpers shared by the learners: zero-phase filtering and noise-robust derivatives."""
from __future__ import annotations

import numpy as np
from scipy import signal


def zero_phase_lowpass(x: np.ndarray, cutoff: float, sample_time: float, order: int = 2) -> np.ndarray:
    """Forward-backward Butterworth low-pass (no phase shift); cutoff <= 0 returns x."""
    if cutoff <= 0:
        return np.asarray(x, float)
    nyquist = 0.5 / sample_time
    if cutoff >= nyquist:
        raise ValueError(f"cut-off {cutoff} Hz is at or above the Nyquist frequency {nyquist} Hz")
    sos = signal.butter(order, cutoff, fs=1.0 / sample_time, output="sos")
    return signal.sosfiltfilt(sos, x)


def smooth_derivative(x: np.ndarray, cutoff: float, sample_time: float) -> np.ndarray:
    """dx/dt of a noisy sampled signal: zero-phase low-pass, then central differences.

    Differencing raw 2 nm sensor noise at 10 kHz gives ~30 um/s of noise; the low-pass
    removes it without the phase lag a causal filter would add.
    """
    return np.gradient(zero_phase_lowpass(x, cutoff, sample_time), sample_time)


def advance(x: np.ndarray, samples: int) -> np.ndarray:
    """x(k + samples), holding the last value: the lead of an ILC update."""
    if samples <= 0:
        return np.asarray(x, float)
    return np.concatenate([x[samples:], np.repeat(x[-1], samples)])
