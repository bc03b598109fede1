"""An identified linear model: the FIR impulse response of one channel of the closed loop.

    x(k) = sum_i h[i] u(k - i),  i = 0 .. n_taps - 1

u is x_r [um] (or u_ff [V]), x the measured position [um]; h has shape (n_taps,) in
um per input unit per sample. Saved as `NAME.npz` (taps and the measured frequency response)
beside `NAME.json` (sample time [s], units, bandwidth [Hz], resonance peak, delay [samples], fit quality).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..results import atomic_write_text, write_npz
from .fit import welch_averages


@dataclass
class FirModel:
    taps: np.ndarray            # (n_taps,) impulse response [x unit / u unit]
    sample_time: float          # [s]
    input: str = "x_r"
    output: str = "x"
    input_unit: str = "um"
    output_unit: str = "um"
    info: dict = field(default_factory=dict)      # fit quality, excitation, measured FRF summary
    # the measured FRF the model was fitted beside (ident.fit.measured_response: freqs [Hz], response, coherence),
    # where it was saved with the model: what learn.convergence.robust_cutoff measures the model's error by
    measured: dict | None = None

    def response(self, freqs: np.ndarray) -> np.ndarray:
        """G(e^{j w Ts}) at freqs [Hz], shape like freqs (complex, output unit / input unit)."""
        z = np.exp(-2j * np.pi * np.outer(np.asarray(freqs, float), np.arange(len(self.taps))) * self.sample_time)
        return z @ self.taps

    def predict(self, u: np.ndarray) -> np.ndarray:
        """The model's output [output unit] for input u (N,) from rest at u[0]: G (u - u[0]), shape (N,)."""
        u = np.asarray(u, float)
        return np.convolve(u - u[0], self.taps)[:len(u)]

    def on_fft_grid(self, n_fft: int) -> np.ndarray:
        """G on numpy's rfft grid of length n_fft: (n_fft // 2 + 1,) complex; taps beyond n_fft fold onto it
        (circular convolution over n_fft samples: the response to an input repeated every n_fft samples)."""
        folded = np.zeros(n_fft)
        np.add.at(folded, np.arange(len(self.taps)) % n_fft, self.taps)
        return np.fft.rfft(folded)

    @property
    def dc_gain(self) -> float:
        return float(np.sum(self.taps))

    def _magnitude(self) -> tuple[np.ndarray, np.ndarray]:
        """(f, |G(f)|) on a 0.5 Hz grid from 0 to the Nyquist frequency."""
        f = np.arange(0.0, 0.5 / self.sample_time, 0.5)
        return f, np.abs(self.response(f))

    def passes_dc(self) -> bool:
        """Whether the channel passes DC: its step response settles at a tenth of its largest excursion or
        more. Not a u_ff channel that an integrating servo rejects (its step response returns to 0); a loop
        with a resonance peak far above its DC gain does (its step response overshoots, then settles)."""
        step = np.cumsum(self.taps)
        return bool(abs(step[-1]) >= 0.1 * np.max(np.abs(step)))

    def bandwidth(self, drop_db: float = 3.0) -> float:
        """The first frequency [Hz] above 0 where |G| falls `drop_db` below |G(0)| (from the FIR, on a 0.5 Hz
        grid): the band the loop tracks within 3 dB from DC. A resonance beyond it whose peak rises above
        that level again does not extend it (peak() reports it). nan for a channel that does not pass DC
        (passes_dc: u_ff against an integrating servo), or whose |G| never falls that far."""
        if not self.passes_dc():
            return float("nan")
        f, mag = self._magnitude()
        below = np.nonzero(mag < abs(mag[0]) * 10 ** (-drop_db / 20))[0]
        if not len(below):
            return float("nan")
        i = below[0]          # interpolate between the last sample above and the first below
        lvl = abs(mag[0]) * 10 ** (-drop_db / 20)
        return float(f[i - 1] + (f[i] - f[i - 1]) * (mag[i - 1] - lvl) / (mag[i - 1] - mag[i]))

    def peak(self) -> tuple[float, float, float]:
        """The resonance peak: (its frequency [Hz], |G| there [output unit / input unit], its height above
        |G(0)| [dB], nan for a channel that does not pass DC): the largest |G| above 0 Hz on the 0.5 Hz grid
        (at a low frequency, a fraction of a dB, for a loop without one)."""
        f, mag = self._magnitude()
        i = 1 + int(np.argmax(mag[1:]))
        height = 20 * np.log10(mag[i] / mag[0]) if self.passes_dc() and mag[0] > 0 else float("nan")
        return float(f[i]), float(mag[i]), float(height)

    def rise_bandwidth(self) -> float:
        """0.35 / t_rise [Hz], t_rise the 10-90 % rise time of the model's step response: the
        first-order estimate `reflearn validate` reports from a measured step."""
        if np.isnan(self.bandwidth()):
            return float("nan")
        step = np.cumsum(self.taps) / self.dc_gain
        t10, t90 = (int(np.nonzero(step >= f)[0][0]) for f in (0.1, 0.9))
        return 0.35 / (max(t90 - t10, 1) * self.sample_time)

    def delay(self, share: float = 0.25) -> int:
        """Dead time [samples] beyond the zero-order hold: the first tap above `share` of max|h|, less
        one (a sampled loop answers at the earliest one sample after its input changes)."""
        first = int(np.nonzero(np.abs(self.taps) > share * np.max(np.abs(self.taps)))[0][0])
        return max(first - 1, 0)

    def summary(self) -> dict:
        peak_hz, peak_gain, peak_db = self.peak()
        return {"input": self.input, "output": self.output, "input_unit": self.input_unit,
                "output_unit": self.output_unit, "sample_time": self.sample_time, "n_taps": len(self.taps),
                "dc_gain": self.dc_gain, "bandwidth_hz": self.bandwidth(), "peak_hz": peak_hz,
                "peak_gain": peak_gain, "peak_db": peak_db,
                "rise_bandwidth_hz": self.rise_bandwidth(), "delay_samples": self.delay(),
                "delay_s": self.delay() * self.sample_time, **self.info}

    def save(self, path: str | Path, frf: dict | None = None) -> Path:
        """Write PATH.npz (taps, and the measured FRF `frf` = {freqs, response, coherence}) and PATH.json."""
        path = Path(path).with_suffix("")
        write_npz(path.with_suffix(".npz"), {"taps": self.taps, "sample_time": self.sample_time, **(frf or {})})
        atomic_write_text(path.with_suffix(".json"), json.dumps(self.summary(), indent=2, default=float) + "\n")
        return path.with_suffix(".npz")


def load_model(path: str | Path) -> FirModel:
    """A model saved by FirModel.save (PATH.npz or PATH.json or PATH)."""
    path = Path(path).with_suffix("")
    meta = json.loads(path.with_suffix(".json").read_text())
    data = np.load(path.with_suffix(".npz"))
    keep = ("input", "output", "input_unit", "output_unit")
    info = {k: v for k, v in meta.items() if k not in keep + ("sample_time", "n_taps", "dc_gain", "bandwidth_hz",
                                                                 "rise_bandwidth_hz", "delay_samples", "delay_s",
                                                                 "peak_hz", "peak_gain", "peak_db")}
    measured = None
    if all(k in data.files for k in ("freqs", "response", "coherence")):
        measured = {k: np.asarray(data[k]) for k in ("freqs", "response", "coherence")}
        # saved before the count was: Welch's over info["samples"] at its 2048-sample segments
        measured["averages"] = int(data["averages"]) if "averages" in data.files else \
            welch_averages(int(info.get("samples", 2048)))
    return FirModel(np.asarray(data["taps"], float), float(data["sample_time"]), **{k: meta[k] for k in keep},
                    info=info, measured=measured)
