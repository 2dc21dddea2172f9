"""The loudspeaker's and the microphones' responses, which a real rig's every RIR carries.

A world names them (``WorldConfig.loudspeaker``, ``.microphones``: one for all four, or a list of
four), each one of:

- ``"ideal"`` (the default): a unit impulse, the RIR as the room alone makes it;
- ``{"file": "path.npz"}``: a measured impulse response, arrays ``ir`` and ``fs`` (resampled to the
  world's rate if it differs), e.g. a loudspeaker's direct-path pulse measured in an anechoic room;
- ``{"model": {...}}``: a parametric response (``TransducerModel``): a band-pass of the given edges
  and order, a capsule's resonance, and a baffle edge's diffraction (a delayed, weaker, inverted
  copy of the direct sound).

The world convolves every RIR it renders with the loudspeaker's response and that microphone's,
whatever engine rendered it, so the direct path of a rendered RIR is the pair's response, delayed.
The estimator never reads any of this: it learns the pair from the RIRs (``roomhear_svc.estimation.
transducer``). Optional, for a real loudspeaker's beaming: ``directivity`` is not modelled here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import signal


class TransducerError(ValueError):
    """A transducer spec the simulator cannot build; the message names the field."""


@dataclass(frozen=True)
class TransducerModel:
    """A parametric transducer response; frequencies in Hz, times in seconds."""

    band_hz: tuple[float, float] = (100.0, 14_000.0)
    order: int = 4  # Butterworth band-pass order (each edge)
    resonance_hz: float | None = None  # a capsule's or a cone's resonance (a peaking filter)
    resonance_q: float = 4.0
    resonance_db: float = 6.0
    baffle_delay_s: float = 0.0  # the baffle edge's diffraction: an inverted copy this much later ...
    baffle_gain: float = 0.0  # ... this much weaker (0: none)
    length_s: float = 0.01  # the response's length (its tail below it is cut)

    def __post_init__(self) -> None:
        lo, hi = self.band_hz
        if not (0 < lo < hi):
            raise TransducerError(f"band_hz: must be two edges 0 < low < high, got {self.band_hz}")
        if not 1 <= self.order <= 8:
            raise TransducerError(f"order: must be in [1, 8], got {self.order}")
        if not 0 <= self.baffle_gain < 1 or not 0 <= self.baffle_delay_s <= 0.005:
            raise TransducerError("baffle_gain: must be in [0, 1) and baffle_delay_s in [0, 0.005] s")
        if not 0.001 <= self.length_s <= 0.1:
            raise TransducerError(f"length_s: must be in [0.001, 0.1] s, got {self.length_s}")

    def response(self, fs: float) -> np.ndarray:
        n = int(round(self.length_s * fs))
        x = np.zeros(n)
        x[0] = 1.0
        hi = min(self.band_hz[1], 0.45 * fs)
        y = signal.sosfilt(signal.butter(self.order, [self.band_hz[0], hi], btype="band", fs=fs, output="sos"), x)
        if self.resonance_hz is not None:
            b, a = _peaking(self.resonance_hz, self.resonance_q, self.resonance_db, fs)
            y = signal.lfilter(b, a, y)
        d = int(round(self.baffle_delay_s * fs))
        if self.baffle_gain > 0 and 0 < d < n:
            y[d:] -= self.baffle_gain * y[: n - d]
        return y


def _peaking(f0: float, q: float, gain_db: float, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """The peaking-EQ biquad of the Audio EQ Cookbook (R. Bristow-Johnson)."""
    a = 10 ** (gain_db / 40)
    w = 2 * np.pi * f0 / fs
    alpha = np.sin(w) / (2 * q)
    b = np.array([1 + alpha * a, -2 * np.cos(w), 1 - alpha * a])
    den = np.array([1 + alpha / a, -2 * np.cos(w), 1 - alpha / a])
    return b / den[0], den / den[0]


def response(spec: Any, fs: float, field: str = "loudspeaker") -> np.ndarray:
    """The impulse response ``spec`` names, at ``fs``; errors name ``field``."""
    if spec is None or spec == "ideal":
        return np.ones(1)
    if isinstance(spec, dict) and set(spec) == {"model"}:
        opts: dict[str, Any] = dict(spec["model"])
        known = TransducerModel.__dataclass_fields__
        unknown = sorted(set(opts) - set(known))
        if unknown:
            raise TransducerError(f"{field}.model: unknown field {unknown[0]!r} (the fields: {', '.join(known)})")
        if "band_hz" in opts:
            opts["band_hz"] = tuple(opts["band_hz"])
        try:
            return TransducerModel(**opts).response(fs)
        except TypeError as exc:
            raise TransducerError(f"{field}.model: {exc}") from None
        except TransducerError as exc:
            raise TransducerError(f"{field}.model.{exc}") from None
    if isinstance(spec, dict) and set(spec) == {"file"}:
        path = Path(spec["file"])
        try:
            with np.load(path, allow_pickle=False) as z:
                ir, rate = np.asarray(z["ir"], dtype=float).reshape(-1), float(z["fs"])
        except (OSError, KeyError, ValueError) as exc:
            raise TransducerError(f"{field}.file: cannot read {path} as an npz of ir and fs ({exc})") from None
        if rate != fs:
            g = np.gcd(int(round(fs)), int(round(rate)))
            ir = signal.resample_poly(ir, int(round(fs)) // g, int(round(rate)) // g)
        return ir / max(float(np.abs(ir).max()), 1e-300)
    raise TransducerError(f'{field}: "ideal", {{"file": "x.npz"}} or {{"model": {{...}}}}, got {spec!r}')


def pair_responses(loudspeaker: Any, microphones: Any, fs: float, n_mics: int) -> np.ndarray | None:
    """Each microphone's whole path response (the loudspeaker's convolved with its own), or None: ideal."""
    mics = microphones if isinstance(microphones, list) else [microphones] * n_mics
    if len(mics) != n_mics:
        raise TransducerError(f"microphones: one spec, or a list of {n_mics}, got {len(mics)}")
    if (loudspeaker in (None, "ideal")) and all(m in (None, "ideal") for m in mics):
        return None
    spk = response(loudspeaker, fs)
    parts = [np.convolve(spk, response(m, fs, f"microphones[{k}]")) for k, m in enumerate(mics)]
    out = np.zeros((n_mics, max(p.size for p in parts)))
    for k, p in enumerate(parts):
        out[k, : p.size] = p
    return out


def apply(rirs: np.ndarray, responses: np.ndarray | None) -> np.ndarray:
    """Every RIR (rows) through its microphone's path response, at the RIR's own length."""
    if responses is None:
        return rirs
    n = rirs.shape[-1]
    return signal.fftconvolve(rirs, responses, axes=-1)[..., :n]
