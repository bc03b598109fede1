"""Signal helpers shared by the learners, the DNN's features and the tasks: zero-phase filtering, the lead of an
ILC update, the minimum-jerk shape of the moves between rest and a task."""
from __future__ import annotations

import numpy as np


def zero_phase_lowpass(x: np.ndarray, cutoff: float, sample_time: float, order: int = 2, axis: int = -1,
                       periodic: bool = False) -> np.ndarray:
    """Forward-backward Butterworth low-pass (no phase shift) along `axis` (0 for an (N, axes) run
    array: each axis filtered in time); cutoff <= 0 returns x. periodic: x repeats every N samples (trials
    back to back): filtered circularly, by |H|^2 on its DFT (the forward-backward filter's steady state)."""
    if cutoff <= 0:
        return np.asarray(x, float)
    nyquist = 0.5 / sample_time
    if cutoff >= nyquist:
        raise ValueError(f"cut-off {cutoff} Hz is at or above the Nyquist frequency {nyquist} Hz")
    from scipy import signal      # deferred: scipy.signal takes longer to import than numpy itself
    sos = signal.butter(order, cutoff, fs=1.0 / sample_time, output="sos")
    if not periodic:
        return signal.sosfiltfilt(sos, x, axis=axis)
    n = np.shape(x)[axis]
    _, h = signal.sosfreqz(sos, worN=np.fft.rfftfreq(n, sample_time), fs=1.0 / sample_time)
    shape = [1] * np.ndim(x)
    shape[axis] = len(h)
    return np.fft.irfft(np.fft.rfft(x, axis=axis) * (np.abs(h) ** 2).reshape(shape), n, axis=axis)


def minimum_jerk_shape(s: np.ndarray) -> np.ndarray:
    """10 s^3 - 15 s^4 + 6 s^5: from 0 at s = 0 to 1 at s = 1, speed and acceleration 0 at both ends."""
    return s * s * s * (10 - 15 * s + 6 * s * s)


def check_lead(lead) -> None:
    """ValueError unless an ILC's lead is a whole number of samples, >= 0."""
    if int(lead) != lead or lead < 0:
        raise ValueError(f"lead = {lead!r}: a whole number of samples, >= 0")


def lead_too_long(lead: int, samples: int) -> str | None:
    """Why an ILC's lead of `lead` samples cannot act on a task of `samples` samples, or None."""
    return None if lead < samples else \
        f"learner_options.lead = {lead} samples is not shorter than the task ({samples} samples)"


def advance(x: np.ndarray, samples: int) -> np.ndarray:
    """x(k + samples), holding the last value: the lead of an ILC update."""
    if samples <= 0:
        return np.asarray(x, float)
    return np.concatenate([x[samples:], np.repeat(x[-1], samples)])
