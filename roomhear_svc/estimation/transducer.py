"""The loudspeaker and microphones' own response, learnt from the direct paths, and removed.

A real rig's RIR is the room's impulse response convolved with its transducers' (a loudspeaker's
band limits, its ringing, a baffle's diffraction, a capsule's resonance): every arrival is a copy of
one pulse of several lobes, a few milliseconds long, not an impulse. Picking peaks per channel then
finds a lobe of the direct path's ringing, or nothing, where the echoes sit in its tail.

Every stop records that pulse by itself: the direct path, whose geometry the arms' encoders give. So
``learn`` cuts each channel's direct path out, aligns them to one another (cross-correlation, to a
fraction of a sample), and averages them: the echoes that fall inside a window differ from channel
to channel and average away, the pulse does not. ``Transducer.equalise`` then divides it out of every
RIR (a Wiener inverse: where the pulse has no energy, nothing is amplified), which turns each arrival
back into one zero-phase, band-limited peak at its time. Nothing here reads the simulator's
transducer: the estimate is the RIRs' own.

The equalised RIRs' time origin: the direct paths it was learnt from are put back where the geometry
says they are, on average (``Transducer.offset_s``), so a latency the transducers add (their group
delay) does not bias every range.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import signal

from roomhear_svc.estimation.toa import parabolic_peak

PRE_S = 5e-4  # the pulse window before the direct path's peak ...
POST_S = 3e-3  # ... and after it: a loudspeaker rings; echoes inside it average out over the channels
SEARCH_S = (3e-4, 2e-3)  # where the direct path's peak is looked for, before and after the geometry's time
REGULARISATION = 1e-2  # Wiener: the inverse is held to 1 / (REGULARISATION * the pulse's peak power)
COMPACT_SAMPLES = 2  # a pulse's core: this many samples either side of its peak ...
COMPACT_ENOUGH = 0.85  # ... holding this fraction of its energy: an impulse already, nothing to divide out


@dataclass(frozen=True)
class Transducer:
    """The learnt pulse (unit energy; index 0 is ``PRE_S`` before its peak) and what it came from.

    ``offset_s``: the time of an equalised RIR's sample 0 after the original's: an equalised peak at
    ``t`` is an arrival at ``t + offset_s``. Measured once, on the channels it was learnt from, as
    where their equalised direct paths fall against the geometry's times; fixed after that, so that
    the direct paths of later sweeps still measure the speed of sound.
    """

    pulse: np.ndarray
    fs_hz: float
    channels: int  # direct paths averaged
    coherence: float  # mean correlation of the aligned direct paths with the pulse (1: all alike)
    offset_s: float = 0.0

    @property
    def compactness(self) -> float:
        """The pulse's energy within ``COMPACT_SAMPLES`` of its peak (1: an impulse; a sinc at a
        fraction of a sample's delay, 0.9 or more; a loudspeaker's ringing pulse, far less)."""
        i = int(np.argmax(np.abs(self.pulse)))
        core = self.pulse[max(0, i - COMPACT_SAMPLES) : i + COMPACT_SAMPLES + 1]
        return float(np.sum(core**2) / max(float(np.sum(self.pulse**2)), 1e-300))

    @property
    def needed(self) -> bool:
        """Whether there is anything to divide out: a pulse already as compact as an ideal transducer's
        band-limited impulse is left alone (dividing it out would only reshape the noise)."""
        return self.compactness < COMPACT_ENOUGH

    def _power(self, nfft: int) -> tuple[np.ndarray, np.ndarray]:
        p = np.fft.rfft(self.pulse, nfft)
        return p, np.abs(p) ** 2

    def sidelobes(self) -> np.ndarray:
        """What one arrival looks like once equalised, as a bound: ``out[n]`` is the largest |value| at
        ``n`` samples either side of its peak, relative to the peak (``out[0] = 1``). The pulse is never
        inverted exactly (its notches are held by the regularisation), so an arrival leaves sidelobes,
        and a peak below a stronger arrival's is not an echo (``toa.pick``'s ``sidelobes``)."""
        nfft = int(2 ** np.ceil(np.log2(4 * self.pulse.size)))
        _, power = self._power(nfft)
        g = np.fft.irfft(power / (power + REGULARISATION * float(power.max())), nfft)  # zero-phase
        n = self.pulse.size
        both = np.maximum(np.abs(g[: n + 1]), np.abs(np.r_[g[0], g[::-1][:n]]))
        return both / max(float(both[0]), 1e-300)

    def equalise(self, h: np.ndarray) -> np.ndarray:
        """Every channel of ``h`` (channels x samples, or more axes before) with the pulse divided out
        (a Wiener inverse), peak-normalised; time it by ``offset_s``.

        The inverse moves every arrival earlier by the pulse's lead (its peak's index, ``PRE_S``), so
        ``h`` is padded by as much in front: a direct path sooner than that (0.29 ms at the arms' 0.1 m)
        would otherwise wrap round the transform's end and be cut, and the calibration sweep at the
        shortest extension, which separates c from a latency, heard nothing."""
        h = np.asarray(h, dtype=float)
        n = h.shape[-1]
        lead = int(np.argmax(np.abs(self.pulse)))  # the pulse's peak: what the inverse moves every arrival back by
        nfft = int(2 ** np.ceil(np.log2(n + lead + self.pulse.size)))
        p, power = self._power(nfft)
        inv = np.conj(p) / (power + REGULARISATION * float(power.max()))
        pad = [(0, 0)] * (h.ndim - 1) + [(lead, 0)]
        y = np.fft.irfft(np.fft.rfft(np.pad(h, pad), nfft, axis=-1) * inv, nfft, axis=-1)[..., :n]
        return y / max(float(np.abs(y).max()), 1e-300)

    def timed(self, h: np.ndarray, expect_s: np.ndarray) -> Transducer:
        """This pulse with its ``offset_s`` measured on ``h``'s direct paths (``expect_s``: the geometry's
        times, relative to ``h``'s sample 0): the median of their equalised peaks' lags."""
        y = self.equalise(h)
        n = y.shape[-1]
        lags = []
        for k in range(y.shape[0]):
            e = (expect_s[k] - PRE_S) * self.fs_hz  # the pulse's start, were there no latency
            lo = max(0, int(np.floor(e - SEARCH_S[0] * self.fs_hz)))
            hi = min(n, int(np.ceil(e + SEARCH_S[1] * self.fs_hz)) + 1)
            if hi - lo >= 3:
                j = lo + int(np.argmax(y[k, lo:hi]))
                lags.append(expect_s[k] - parabolic_peak(y[k], j) / self.fs_hz)
        return replace(self, offset_s=float(np.median(lags)) if lags else PRE_S)


def _shift(x: np.ndarray, frac: float) -> np.ndarray:
    """``x`` delayed by ``frac`` samples (|frac| <= 1), band-limited (a phase ramp)."""
    n = int(2 ** np.ceil(np.log2(2 * x.size)))
    f = np.fft.rfftfreq(n)
    return np.fft.irfft(np.fft.rfft(x, n) * np.exp(-2j * np.pi * f * frac), n)[: x.size]


def learn(h: np.ndarray, expect_s: np.ndarray, fs: float, post_s: float = POST_S) -> Transducer | None:
    """The pulse every direct path of ``h`` (channels x samples) is a copy of; None if none is found.

    ``expect_s``: each channel's direct-path time from the geometry (relative to sample 0). Each
    channel's window is normalised to unit energy (the nearer microphones are louder, not more
    trustworthy), aligned to the template by its cross-correlation peak (to a fraction of a sample),
    its sign matched; the template starts as the strongest direct path and becomes the mean of the
    aligned windows, three times. ``post_s``: the window after the peak; an echo that comes at the same
    delay on every channel (the floor under an array whose arms are all one length) would be taken for
    the pulse's own ringing, so a caller that knows when the first such echo comes ends it before.
    """
    pre, post = int(round(PRE_S * fs)), int(round(min(post_s, POST_S) * fs))
    slack = int(round(2e-4 * fs)) + 2  # the alignment's search either side
    # zeros before sample 0 (a microphone 0.1 m away hears the direct path 28 samples in at 96 kHz,
    # before a window PRE_S long could start)
    h = np.pad(np.asarray(h, dtype=float), ((0, 0), (pre + slack, 0)))
    expect_s = np.asarray(expect_s, dtype=float) + (pre + slack) / fs
    wins, strength = [], []
    for k in range(h.shape[0]):
        e = expect_s[k] * fs
        lo = max(pre + slack, int(np.floor(e - SEARCH_S[0] * fs)))
        hi = min(h.shape[1] - post - slack, int(np.ceil(e + SEARCH_S[1] * fs)) + 1)
        if hi - lo < 3:
            continue
        env = np.abs(signal.hilbert(h[k, lo - pre : hi + post]))[pre : pre + hi - lo]
        p = lo + int(np.argmax(env))
        seg = h[k, p - pre - slack : p + post + slack + 1]
        norm = float(np.linalg.norm(seg[slack:-slack]))
        if norm > 0:
            wins.append(seg / norm)
            strength.append(float(env.max()) / norm)
    if len(wins) < 2:
        return None
    segs = np.array(wins)
    tmpl = segs[int(np.argmax(strength)), slack:-slack]
    for _ in range(3):
        aligned, corr = [], []
        for seg in segs:
            xc = np.correlate(seg, tmpl, mode="valid")  # lag 0 .. 2 slack
            j = int(np.argmax(np.abs(xc)))
            frac = parabolic_peak(np.abs(xc), j) - j
            s = float(np.sign(xc[j])) or 1.0
            w = _shift(seg, -frac)[j : j + tmpl.size] * s
            aligned.append(w)
            corr.append(float(np.abs(xc[j])) / max(float(np.linalg.norm(tmpl)), 1e-300))
        tmpl = np.mean(aligned, axis=0)
    taper = signal.windows.tukey(tmpl.size, 0.2)
    pulse = tmpl * taper
    pulse /= max(float(np.linalg.norm(pulse)), 1e-300)
    return Transducer(pulse, float(fs), len(wins), float(np.mean(corr))).timed(h, expect_s)  # padded alike
