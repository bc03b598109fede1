"""Identification from one run: FIR taps by regularised least squares, and the nonparametric
frequency response with its coherence (Welch)."""
from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view


def fit_fir(u: np.ndarray, y: np.ndarray, n_taps: int, decay: float = 0.98, gamma: float = 1e-6) -> np.ndarray:
    """Impulse response h, shape (n_taps,), of y(k) = sum_i h[i] u(k - i) from one record (u, y of
    shape (N,), N >> n_taps) that starts at rest: u and y are taken relative to their first
    samples, and u before the record is that first value (the loop's initial condition).

    Regularised least squares with a diagonal decaying prior (a DC kernel of Chen and Ljung):
    minimise |y - Phi h|^2 + gamma * tr(Phi'Phi)/n_taps * sum_i h_i^2 / decay^i. A stable
    loop's impulse response decays, so the penalty grows along the taps and keeps the noisy
    tail near zero without shortening the model."""
    u = np.asarray(u, float) - u[0]
    y = np.asarray(y, float) - y[0]
    padded = np.concatenate([np.zeros(n_taps - 1), u])
    phi = sliding_window_view(padded, n_taps)[:, ::-1]           # (N, n_taps): row k = u(k), u(k-1), ...
    gram = phi.T @ phi
    prior = gamma * np.trace(gram) / n_taps / decay ** np.arange(n_taps)
    return np.linalg.solve(gram + np.diag(prior), phi.T @ y)


def welch_averages(samples: int, nperseg: int = 2048) -> int:
    """How many half-overlapping segments Welch's estimate of `samples` samples averages."""
    return max((samples - nperseg) // (nperseg // 2) + 1, 1)


def measured_response(u: np.ndarray, y: np.ndarray, sample_time: float, nperseg: int = 2048) -> dict:
    """H1 estimate P_uy / P_uu with coherence: {freqs [Hz], response (complex), coherence (0..1, magnitude
    squared), averages (Welch's segment count, half-overlapping: what the estimate's variance falls with)}."""
    fs = 1.0 / sample_time
    from scipy import signal      # deferred: scipy.signal takes longer to import than numpy itself
    f, puu = signal.welch(u, fs, nperseg=nperseg)
    _, puy = signal.csd(u, y, fs, nperseg=nperseg)
    _, coh = signal.coherence(u, y, fs, nperseg=nperseg)
    averages = welch_averages(len(u), nperseg)
    return {"freqs": f, "response": puy / np.where(puu > 0, puu, np.inf), "coherence": coh,
            "averages": np.array(averages)}
