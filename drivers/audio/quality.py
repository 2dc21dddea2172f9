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
    """Raise RecordingFault if ``rec`` (channels x samples) is clipped, silent, or came with an xrun."""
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
