"""Is a recording fit to deconvolve? Clipping, silence and dropped buffers, found before they become echoes.

A clipped sweep folds harmonics into the RIR that look like reflections; a
silent channel (a microphone unplugged, a muted output) gives an RIR of
noise; an xrun drops or repeats a buffer and smears every arrival after it.
All three are cheaper to measure again than to explain later, so the audio
driver repeats such a measurement (a bounded number of times) and reports
it if it keeps happening.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CLIP_FRACTION = 0.999  # of full scale: a converter at its rails
CLIP_MIN_SAMPLES = 3  # one sample at the rail can be a legitimate peak
SILENT_DBFS = -80.0  # a channel whose RMS stays below this heard nothing
ZERO_RUN_SAMPLES = 32  # exact zeros in a row between a channel's first and last sound: a buffer of silence


@dataclass
class RecordingFault(RuntimeError):
    """``kind``: ``clipped``, ``silent`` or ``xrun``; ``channel`` the recording channel (None: all)."""

    kind: str
    detail: str
    channel: int | None = None

    def __str__(self) -> str:
        where = f"channel {self.channel}: " if self.channel is not None else ""
        return f"{self.kind}: {where}{self.detail}"


def check_recording(rec: np.ndarray, full_scale: float, xrun: bool = False) -> None:
    """Raise RecordingFault if ``rec`` (channels x samples) is clipped, silent, came with an xrun, or holds
    a run of exact silence between its first and last sound (a gap the device or server filled)."""
    if xrun:
        raise RecordingFault("xrun", "the device reported an input overflow or output underflow")
    if not np.all(np.isfinite(rec)):
        raise RecordingFault("xrun", "the recording holds non-finite samples")
    at_rail = np.sum(np.abs(rec) >= CLIP_FRACTION * full_scale, axis=1)
    for ch, n in enumerate(at_rail):
        if n >= CLIP_MIN_SAMPLES:
            raise RecordingFault("clipped", f"{int(n)} samples at full scale; lower the output or input gain", ch)
    rms = np.sqrt(np.mean(rec**2, axis=1))
    floor = full_scale * 10 ** (SILENT_DBFS / 20)
    for ch, r in enumerate(rms):
        if r < floor:
            level = 20 * np.log10(max(float(r), 1e-300) / full_scale)
            raise RecordingFault("silent", f"RMS {level:.0f} dBFS (below {SILENT_DBFS:.0f} dBFS)", ch)
    for ch in range(rec.shape[0]):
        # A converter with its analog noise, or a room's reverberant tail, never gives a run of exact zeros
        # once the sound has begun; an audio server that missed a deadline fills the gap with them. A gap
        # after the sweep has ended is invisible to the loopback (silent there too) and takes the sweep's
        # last, highest frequencies out of every echo: the room in the loop's RIRs fell to a 0.89
        # correlation with the room's so, no fault reported. Leading and trailing silence is not a gap.
        sounding = np.flatnonzero(rec[ch])
        if sounding.size >= 2:
            run = int(np.max(np.diff(sounding))) - 1
            if run >= ZERO_RUN_SAMPLES:
                raise RecordingFault("xrun", f"{run} samples of exact silence inside the recording: a gap", ch)


LOOPBACK_RESIDUAL_DB = -35.0  # between a card's converters and filters and 32 samples lost (bench/audio_path.py)
LOOPBACK_WINDOW = (64, 2048)  # samples of the loopback's response kept before and after its peak


def device_xrun(status: object) -> bool:
    """Did PortAudio lose samples? Input overflow (capture dropped) or output underflow (a gap played).

    Input underflow alone is not counted: PortAudio sets it when it pads the capture
    before the first buffer arrives, which ALSA's pulse plugin does on every start. One
    inside a sweep shifts the capture after it, and ``check_loopback`` sees that.
    A stand-in device may report a plain bool.
    """
    if status is None or isinstance(status, bool):
        return bool(status)
    return bool(getattr(status, "input_overflow", False) or getattr(status, "output_underflow", False))


def loopback_residual(recorded: np.ndarray, played: np.ndarray) -> tuple[int, float]:
    """(the fitted response's peak, samples; the residual, dB): how far ``recorded`` is from ``played``
    through one short, fixed response.

    The response is fitted to the whole recording (regularised spectral division), then cut
    to a window around its peak and convolved with the sweep again. A wire or a card's
    converters and filters are linear and time-invariant, so that rebuilds the recording to
    their noise and distortion; a buffer dropped, repeated or shifted anywhere in the sweep
    does not fit one response, and leaves a residual far above it.
    """
    from scipy.fft import irfft, next_fast_len, rfft  # noqa: PLC0415

    n = next_fast_len(recorded.size + played.size, real=True)
    x, r = rfft(played, n), rfft(recorded, n)
    power = np.abs(x) ** 2
    h = irfft(r * np.conj(x) / (power + 1e-8 * float(np.max(power))), n)
    k = int(np.argmax(np.abs(h[: recorded.size])))
    keep = np.arange(k - LOOPBACK_WINDOW[0], k + LOOPBACK_WINDOW[1]) % n
    cut = np.zeros(n)
    cut[keep] = h[keep]
    rebuilt = irfft(rfft(cut) * x, n)[: recorded.size]
    energy = float(np.sum(recorded**2))
    return k, 10 * np.log10(max(float(np.sum((recorded - rebuilt) ** 2)), 1e-300) / max(energy, 1e-300))


def check_loopback(recorded: np.ndarray, played: np.ndarray, max_lag: int) -> None:
    """Raise RecordingFault unless the loopback channel is the sweep played through one short, fixed
    response (``loopback_residual``) that peaks within ``max_lag`` samples."""
    k, ratio_db = loopback_residual(recorded, played)
    if k >= max_lag:
        raise RecordingFault("xrun", f"the loopback came back after {k} samples, past max_latency_s ({max_lag})", 0)
    if ratio_db > LOOPBACK_RESIDUAL_DB:
        raise RecordingFault(
            "xrun",
            f"the loopback is not the sweep played through one response (residual {ratio_db:.0f} dB, allowed "
            f"{LOOPBACK_RESIDUAL_DB:.0f}): a buffer was dropped or repeated",
            0,
        )
