"""Simulated audio device: the world renders the room, the measurement chain is the real one.

``fidelity = "sweep"`` plays the sweep through the (optionally distorting)
loudspeaker into the rendered room, adds noise to the recording and
deconvolves it exactly as a real recording is. ``fidelity = "rir"`` hands the
rendered RIR plus noise straight on, for Monte-Carlo runs. SNR is the
direct-path peak over the noise RMS *where the noise enters*: on the
recording for ``sweep``, on the RIR for ``rir``.
"""

from __future__ import annotations

import time
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy import signal

from roomhear_svc.contracts.messages import Measurement, MeasureRequest
from roomhear_svc.measurement.sweep import Sweep, SweepConfig, deconvolve
from sim.world import World, mic_offsets


class SimAudioOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")
    fidelity: Literal["rir", "sweep"] = "rir"
    snr_db: float | None = Field(None, ge=-20, le=200, description="None: no added noise")
    distortion_db: float | None = Field(
        None, ge=-120, le=0, description="loudspeaker nonlinearity k in dB: y = x + k (x^2/A + x^3/A^2); None: linear"
    )
    sweep: SweepConfig = SweepConfig()


class SimAudio:
    def __init__(self, world: World, options: SimAudioOptions) -> None:
        self.world = world
        self.options = options
        self._sweeps: dict[SweepConfig, Sweep] = {}
        self.seq = 0

    def _sweep(self, cfg: SweepConfig) -> Sweep:
        if cfg not in self._sweeps:
            self._sweeps[cfg] = Sweep(cfg)
        return self._sweeps[cfg]

    def measure(self, req: MeasureRequest) -> Measurement:
        w = self.world
        opts = self.options
        cfg = req.sweep or opts.sweep
        fs = w.fs_hz
        if cfg.fs_hz != fs:
            raise ValueError(f"sweep.fs_hz: the simulated device runs at {fs} Hz, got {cfg.fs_hz}")
        n = int(round(req.rir_length_s * fs))
        got = w.render_measurement(req.rir_length_s)
        rirs, peak = got.rirs, got.direct_peak
        noise = np.random.default_rng(np.random.SeedSequence(got.noise_key))
        if opts.fidelity == "rir":
            if opts.snr_db is not None:
                rirs = rirs + noise.standard_normal(rirs.shape) * (peak / 10 ** (opts.snr_db / 20))[:, None]
        else:
            sweep = self._sweep(cfg)
            x = sweep.signal
            if opts.distortion_db is not None:
                k, a = 10 ** (opts.distortion_db / 20), cfg.amplitude
                x = x + k * (x**2 / a + x**3 / a**2)
            rec = signal.oaconvolve(rirs, x[None, :], axes=1)
            if opts.snr_db is not None:
                sigma = cfg.amplitude * peak / 10 ** (opts.snr_db / 20)
                rec = rec + noise.standard_normal(rec.shape) * sigma[:, None]
            rirs = deconvolve(rec, sweep, n)
        self.seq += 1
        return Measurement(
            fs_hz=fs,
            rirs=rirs,
            mics_m=mic_offsets(got.rotation_rad, got.extensions_m),
            timestamp_s=time.time(),
            seq=self.seq,
        )


def create(options: dict[str, Any], world: World) -> SimAudio:
    return SimAudio(world, SimAudioOptions(**options))
