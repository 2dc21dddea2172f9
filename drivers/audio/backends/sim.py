"""Simulated audio device: the world renders the room, the measurement chain is the real one.

``fidelity = "sweep"`` plays the sweep through the (optionally distorting)
loudspeaker into the rendered room, adds noise to the recording and
deconvolves it exactly as a real recording is. ``fidelity = "rir"`` hands the
rendered RIR plus noise straight on, for Monte-Carlo runs. Sweeps averaged in
place (``MeasureRequest.averages``) hear the same room and differ in noise
only: ``sweep`` records each and averages the recordings, ``rir`` draws their
mean noise at once. SNR is the
direct-path peak over the noise RMS *where the noise enters*: on the
recording for ``sweep``, on the RIR for ``rir``.

The simulated converter's full scale sits 6 dB above the loudest clean
sample (a well-set input gain), so a clean recording never clips and the
recording checks of ``drivers.audio.quality`` run on the same path as on a
rig. ``faults`` corrupts chosen attempts on purpose (clipped, silent channel,
xrun) to test that the driver notices them. The next sweep's noise is drawn
between requests (``SimAudio._draw_ahead``), off the sweep's critical path.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from drivers.audio.quality import check_recording
from roomhear_svc.contracts.lifecycle import LifecycleBackend
from roomhear_svc.contracts.messages import Measurement, MeasureRequest
from roomhear_svc.measurement.sweep import Sweep, SweepConfig, convolve, deconvolve
from roomhear_svc.transport import RemoteError
from sim.acoustics import RenderTooLong
from sim.world import World, mic_offsets


class SimAudioOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")
    fidelity: Literal["rir", "sweep"] = "rir"
    snr_db: float | None = Field(None, ge=-20, le=200, description="None: no added noise")
    distortion_db: float | None = Field(
        None, ge=-120, le=0, description="loudspeaker nonlinearity k in dB: y = x + k (x^2/A + x^3/A^2); None: linear"
    )
    sweep: SweepConfig | None = Field(
        None, description="the sweep played; default: the default sweep at the world's rate"
    )
    draw_ahead: bool = Field(True, description="draw the next sweep's noise between requests, at idle priority")
    faults: dict[int, Literal["clipped", "silent", "xrun"]] = Field(
        {}, description="attempt number (1 = the first measure call) -> the fault its recording suffers"
    )

    @model_validator(mode="after")
    def _faults_need_a_recording(self) -> SimAudioOptions:
        if self.faults and self.fidelity != "sweep":
            raise ValueError("faults: recording faults need fidelity = 'sweep' (a rir render has no recording)")
        if any(k < 1 for k in self.faults):
            raise ValueError("faults: attempt numbers start at 1")
        return self


def corrupt(rec: np.ndarray, full_scale: float, kind: str) -> tuple[np.ndarray, bool]:
    """What each fault does to a recording (and whether the device would flag an xrun)."""
    if kind == "clipped":  # the input gain 20 dB too high
        return np.clip(rec * 10.0, -full_scale, full_scale), False
    if kind == "silent":  # the third microphone unplugged: converter noise only
        out = rec.copy()
        out[2] = 1e-6 * full_scale * np.sin(np.arange(rec.shape[1]))
        return out, False
    out = rec.copy()  # xrun: a 1024-sample buffer lost half-way, flagged by the device
    mid = rec.shape[1] // 2
    out[:, mid : mid + 1024] = 0.0
    return out, True


def white(key: Sequence[int], shape: tuple[int, ...]) -> np.ndarray:
    """Unit white noise seeded by a sweep's noise key: the same bits in whichever process draws it."""
    return np.random.default_rng(np.random.SeedSequence(list(key))).standard_normal(shape)


def in_idle_thread(name: str, work: Callable[[], None]) -> threading.Thread:
    """Start ``work`` on a daemon thread that runs only on a CPU with nothing else to do (Linux ``SCHED_IDLE``).

    For work done ahead of need: on the two cores of a laptop or CI machine it must not delay
    the messages of the sweep in hand (docs/performance.md). Only for work that holds the GIL
    little (numpy's draws release it): a thread holding it at idle priority would stall its
    whole process. Elsewhere than Linux the thread keeps its normal priority.
    """

    def run() -> None:
        with contextlib.suppress(AttributeError, OSError):
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        work()

    t = threading.Thread(target=run, name=name, daemon=True)
    t.start()
    return t


class SimAudio(LifecycleBackend):
    def __init__(self, world: World, options: SimAudioOptions) -> None:
        self.world = world
        self.options = options
        self._sweeps: dict[SweepConfig, Sweep] = {}
        self.seq = 0
        self.attempts = 0
        self.drawn_ahead = 0  # sweeps whose noise was ready when they were heard
        self._ahead: tuple[tuple[int, ...], tuple[int, ...], Future[np.ndarray]] | None = None

    def _sweep(self, cfg: SweepConfig) -> Sweep:
        if cfg not in self._sweeps:
            self._sweeps[cfg] = Sweep(cfg)
        return self._sweeps[cfg]

    def measure(self, req: MeasureRequest, started: Callable[[], None] | None = None) -> Measurement:
        self.require_active("measure")
        w = self.world
        opts = self.options
        fs = w.fs_hz
        cfg = req.sweep or opts.sweep or SweepConfig(fs_hz=fs)
        if cfg.fs_hz != fs:
            raise ValueError(f"sweep.fs_hz: the simulated device runs at {fs} Hz, got {cfg.fs_hz}")
        n = int(round(req.rir_length_s * fs))
        if started is not None:  # the simulated sweep is the computation that follows
            started()
        sweeps = req.averages
        try:
            got = w.render_measurement(req.rir_length_s, sweeps)
        except (RenderTooLong, RemoteError) as exc:  # the world's memory budget: this request's field
            if isinstance(exc, RemoteError) and exc.field != "duration_s":
                raise
            why = exc.message if isinstance(exc, RemoteError) else str(exc).split(": ", 1)[1]
            raise RemoteError("invalid_request", why, "rir_length_s") from None
        rirs, peak = got.rirs, got.direct_peak

        if opts.fidelity == "rir":
            self.attempts += sweeps
            if opts.snr_db is not None:
                # The mean of the sweeps' independent white noise is white noise sqrt(sweeps) times
                # weaker: drawn once, the same in distribution as drawing each sweep's and averaging.
                sigma = peak / 10 ** (opts.snr_db / 20) / np.sqrt(sweeps)
                rirs = rirs + white(got.noise_keys[0], rirs.shape) * sigma[:, None]
        else:
            sweep = self._sweep(cfg)
            x = sweep.signal
            if opts.distortion_db is not None:
                k, a = 10 ** (opts.distortion_db / 20), cfg.amplitude
                x = x + k * (x**2 / a + x**3 / a**2)
            clean = convolve(rirs, x, sweep if opts.distortion_db is None else None)  # what every sweep hears
            sigma = cfg.amplitude * peak / 10 ** (opts.snr_db / 20) if opts.snr_db is not None else None
            full_scale = 0.0
            total: np.ndarray | None = None
            for j in range(sweeps):
                self.attempts += 1
                rec = clean if sigma is None else clean + self._noise(got.noise_keys[j], clean.shape) * sigma[:, None]
                if j == 0:  # the input gain, set once for the sweeps in place
                    full_scale = 2.0 * float(np.max(np.abs(rec)))
                xrun = False
                if (fault := opts.faults.get(self.attempts)) is not None:
                    rec, xrun = corrupt(rec, full_scale, fault)
                check_recording(rec, full_scale, xrun)
                total = rec if total is None else total + rec
            assert total is not None
            # Deconvolution is linear: the mean of the recordings gives the mean of their RIRs.
            rirs = deconvolve(total if sweeps == 1 else total / sweeps, sweep, n)
            if sigma is not None and opts.draw_ahead:
                self._draw_ahead(got.noise_keys[-1], clean.shape)
        self.seq += 1
        return Measurement(
            fs_hz=fs,
            rirs=rirs,
            mics_m=mic_offsets(got.rotation_rad, got.extensions_m),
            timestamp_s=time.time(),
            seq=self.seq,
            averages=sweeps,
        )

    def _noise(self, key: list[int], shape: tuple[int, ...]) -> np.ndarray:
        """Unit white noise of the sweep with noise seed ``key``: the one drawn ahead if it is this one
        and is ready. Never waited for: on a machine kept busy by other work an idle-priority thread
        may not run for seconds, and the sweep then draws its own (the same bits)."""
        ahead, self._ahead = self._ahead, None
        if ahead is not None and ahead[0] == tuple(key) and ahead[1] == shape and ahead[2].done():
            self.drawn_ahead += 1
            return ahead[2].result()
        return white(key, shape)

    def wait_ahead(self, timeout_s: float) -> bool:
        """Wait until the noise being drawn ahead is ready (True; False: none is, or not in time), for a
        caller that wants it used however busy the machine is: a sweep never waits for it."""
        ahead = self._ahead
        if ahead is None:
            return False
        with contextlib.suppress(TimeoutError):
            ahead[2].result(timeout=timeout_s)
        return ahead[2].done()

    def _draw_ahead(self, last: list[int], shape: tuple[int, ...]) -> None:
        """Draw the next sweep's recording noise, at idle priority, while the device waits for it.

        The world numbers its sweeps, so the next one's seed is the last one's plus one
        (if it is not, ``_noise`` draws afresh: the same bits either way). Through the
        services it is drawn while the messages of the next arm move travel, off the
        sweep's critical path; docs/performance.md has what that gains.
        """
        key = (*last[:-1], last[-1] + 1)
        fut: Future[np.ndarray] = Future()

        def draw() -> None:
            try:
                fut.set_result(white(key, shape))
            except BaseException as exc:  # handed to the sweep that uses it
                fut.set_exception(exc)

        in_idle_thread("sim-audio/noise", draw)
        self._ahead = (key, shape, fut)

    def on_halt(self) -> None:
        """A simulated sweep takes no time: nothing is playing to silence."""


def create(options: dict[str, Any], world: World) -> SimAudio:
    return SimAudio(world, SimAudioOptions(**options))
