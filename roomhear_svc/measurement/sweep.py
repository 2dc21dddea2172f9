"""Exponential sine sweep (Farina 2000): excitation, inverse filter, deconvolution.

The sweep's harmonic distortion products deconvolve to *negative* times
(``T ln(n) / ln(f2/f1)`` before the linear response), so keeping only the
samples from lag zero on windows them out.
"""

from __future__ import annotations

import math
from functools import cached_property

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy.fft import irfft, next_fast_len, rfft


class SweepConfig(BaseModel):
    """Parameters of an ascending exponential sweep. Units: seconds and hertz."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    fs_hz: float = Field(96_000, ge=8_000, le=384_000, description="sample rate")
    duration_s: float = Field(1.0, gt=0.05, le=30.0, description="sweep length, fades included")
    f_start_hz: float = Field(20.0, gt=0.0, description="start frequency")
    f_stop_hz: float | None = Field(None, gt=0.0, description="stop frequency; default Nyquist")
    fade_in_s: float = Field(0.05, ge=0.0, description="raised-cosine fade-in")
    fade_out_s: float = Field(0.003, ge=0.0, description="raised-cosine fade-out")
    amplitude: float = Field(0.5, gt=0.0, le=1.0, description="peak level, full scale = 1")

    @model_validator(mode="after")
    def _check(self) -> SweepConfig:
        nyq = self.fs_hz / 2
        stop = self.stop_hz
        if stop > nyq:
            raise ValueError(f"f_stop_hz: must be at most fs_hz / 2 = {nyq} Hz, got {stop}")
        if not self.f_start_hz < stop / 2:
            raise ValueError(
                f"f_start_hz: must be below f_stop_hz / 2 = {stop / 2} Hz (an octave at least), got {self.f_start_hz}"
            )
        if self.fade_in_s + self.fade_out_s >= self.duration_s / 2:
            raise ValueError(
                f"fade_in_s: fade_in_s + fade_out_s must be below duration_s / 2 = {self.duration_s / 2} s"
            )
        return self

    @property
    def stop_hz(self) -> float:
        return self.fs_hz / 2 if self.f_stop_hz is None else self.f_stop_hz


class Sweep:
    """An exponential sweep and its amplitude-compensated inverse filter."""

    def __init__(self, config: SweepConfig | None = None) -> None:
        self.config = config or SweepConfig()
        self._spectra: dict[tuple[str, int], np.ndarray] = {}

    @cached_property
    def signal(self) -> np.ndarray:
        """The excitation: sin(2 pi f1 T / R (exp(t R / T) - 1)), R = ln(f2 / f1), faded at both ends."""
        cfg = self.config
        n = int(round(cfg.duration_s * cfg.fs_hz))
        t = np.arange(n) / cfg.fs_hz
        rate = math.log(cfg.stop_hz / cfg.f_start_hz)
        phase = 2 * math.pi * cfg.f_start_hz * cfg.duration_s / rate * np.expm1(t * rate / cfg.duration_s)
        x = np.sin(phase)
        fi, fo = int(round(cfg.fade_in_s * cfg.fs_hz)), int(round(cfg.fade_out_s * cfg.fs_hz))
        if fi:
            x[:fi] *= 0.5 - 0.5 * np.cos(np.pi * np.arange(fi) / fi)
        if fo:
            x[n - fo :] *= 0.5 + 0.5 * np.cos(np.pi * np.arange(1, fo + 1) / fo)
        return cfg.amplitude * x

    @cached_property
    def inverse(self) -> np.ndarray:
        """Time-reversed sweep with a +6 dB/octave envelope, scaled to unit gain mid-band.

        The sweep dwells equally long on every octave, so its spectrum falls as
        1/f in power; the envelope undoes that, and the scaling makes the
        deconvolved direct path keep the amplitude of the true response.
        """
        cfg = self.config
        x = self.signal
        n = x.shape[0]
        t = np.arange(n) / cfg.fs_hz
        rate = math.log(cfg.stop_hz / cfg.f_start_hz)
        inv = x[::-1] * np.exp(-t * rate / cfg.duration_s)
        nfft = 1 << (2 * n - 1).bit_length()
        g = np.abs(np.fft.rfft(x, nfft) * np.fft.rfft(inv, nfft))
        f = np.fft.rfftfreq(nfft, 1 / cfg.fs_hz)
        band = (f > 2 * cfg.f_start_hz) & (f < cfg.stop_hz / 2)
        return inv / float(np.median(g[band]))

    def spectrum(self, which: str, size: int) -> np.ndarray:
        """rfft of ``signal`` or ``inverse`` at ``size`` points, computed once per size."""
        key = (which, size)
        if key not in self._spectra:
            self._spectra[key] = rfft(getattr(self, which), size)
        return self._spectra[key]

    @property
    def noise_gain(self) -> float:
        """RMS gain from white noise in a recording to noise in the deconvolved RIR."""
        return float(np.linalg.norm(self.inverse))

    @property
    def processing_gain_db(self) -> float:
        """How much the RIR's peak-to-noise ratio exceeds the recording's SNR.

        Recording SNR: direct-path peak in the recording (``amplitude / d``) over the
        noise RMS. After deconvolution the direct peak is ``1 / d`` and the noise RMS
        is ``noise_gain`` times larger, so the RIR's ratio is higher by
        ``-20 log10(amplitude * noise_gain)`` (41 dB for the default 1 s sweep at 96 kHz).
        """
        return -20.0 * math.log10(self.config.amplitude * self.noise_gain)

    def harmonic_lag_s(self, order: int) -> float:
        """How far before the linear response the ``order``-th harmonic lands."""
        cfg = self.config
        return cfg.duration_s * math.log(order) / math.log(cfg.stop_hz / cfg.f_start_hz)


def deconvolve(recording: np.ndarray, sweep: Sweep, rir_samples: int, latency_samples: int = 0) -> np.ndarray:
    """RIRs (rows) from recordings (rows) of ``sweep``: sample 0 = emission.

    ``latency_samples``: playback-to-capture delay of the device (measured on a
    loopback channel); it is removed so that sample 0 is the acoustic emission.
    Only lags >= 0 are kept, which drops the harmonic-distortion responses.

    Only ``rir_samples`` lags of the full convolution are wanted, so it is done as
    one circular convolution just long enough that none of them wraps (about
    half the full length, and the inverse filter's spectrum is kept per length):
    a quarter of the time of the whole linear convolution.
    """
    rec = np.atleast_2d(np.asarray(recording, dtype=float))
    inv = sweep.inverse
    lag0 = inv.shape[0] - 1 + int(latency_samples)
    need = lag0 + rir_samples
    full = rec.shape[1] + inv.shape[0] - 1
    if full < need:
        raise ValueError(
            f"recording: {rec.shape[1]} samples is too short; the sweep, the latency and "
            f"{rir_samples} RIR samples need {need - inv.shape[0] + 1}"
        )
    # Lag k of a circular convolution of length L is y[k] + y[k - L] + y[k + L]; for
    # lag0 <= k < need both aliases vanish when L >= need and L >= full - lag0.
    size = next_fast_len(max(need, full - lag0, rec.shape[1], inv.shape[0]), real=True)
    spec = rfft(rec, size, axis=1) * sweep.spectrum("inverse", size)
    return irfft(spec, size, axis=1)[:, lag0:need]


def convolve(rirs: np.ndarray, x: np.ndarray, sweep: Sweep | None = None) -> np.ndarray:
    """Rows of ``rirs`` each convolved with ``x`` (full length), by one FFT of a fast length.

    ``sweep``: ``x`` is that sweep's ``signal``, whose spectrum the sweep keeps per length.
    """
    h = np.atleast_2d(np.asarray(rirs, dtype=float))
    n = h.shape[1] + x.shape[0] - 1
    size = next_fast_len(n, real=True)
    xs = rfft(x, size) if sweep is None else sweep.spectrum("signal", size)
    return irfft(rfft(h, size, axis=1) * xs, size, axis=1)[:, :n]
