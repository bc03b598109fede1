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
    if periodic:
        n = np.shape(x)[axis]
        gain = lowpass_response(np.fft.rfftfreq(n, sample_time), cutoff, sample_time, order)
        shape = [1] * np.ndim(x)
        shape[axis] = len(gain)
        return np.fft.irfft(np.fft.rfft(x, axis=axis) * gain.reshape(shape), n, axis=axis)
    from scipy import signal      # deferred: scipy.signal takes longer to import than numpy itself
    sos = signal.butter(order, cutoff, fs=1.0 / sample_time, output="sos")
    return signal.sosfiltfilt(sos, x, axis=axis)


def lowpass_response(freqs: np.ndarray, cutoff: float, sample_time: float, order: int = 2) -> np.ndarray:
    """|B(f)|^2 of zero_phase_lowpass (Butterworth run forward and backward) at freqs [Hz]: real, >= 0."""
    if cutoff <= 0:
        return np.ones_like(freqs, dtype=float)
    from scipy import signal
    sos = signal.butter(order, cutoff, fs=1.0 / sample_time, output="sos")
    _, h = signal.sosfreqz(sos, worN=np.asarray(freqs, float), fs=1.0 / sample_time)
    return np.abs(h) ** 2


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
