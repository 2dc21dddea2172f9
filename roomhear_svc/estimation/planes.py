"""Reflecting planes from RIRs of any microphone layout in 3D, the source's position known roughly.

For ``roomhear locate`` on RIRs recorded by anyone: a loudspeaker at ``source``
and M >= 4 microphones anywhere (not collinear, not all in one plane with the
source), in one frame. Steps, each a pure function:

1. ``fit_source``: every channel's direct path, aligned to one pulse shape (the
   loudspeaker's own response, learnt from the channels themselves), then the
   source's position from those times (least squares, an outlier dropped).
2. ``echo_times``: the echoes of each channel, matched against that pulse shape
   (the loudspeaker's response removed) and picked as peaks of its envelope.
3. ``find_planes``: a plane is the bisector of the source and its image, so the
   space of planes (a normal, a distance from the source) is searched for those
   whose image predicts an echo at many channels; each is then refitted from the
   echoes it explains (3D multilateration of the image) and kept only if it is
   not a higher-order image (its reflection points lie inside the planes nearer
   the source). A plane whose echoes do not agree within ``RESOLVED_SPREAD_M`` or
   that too few channels hear is reported with ``resolved: false``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import optimize, signal

from roomhear_svc.estimation.gravity import Scored, gravity_planes
from roomhear_svc.estimation.toa import parabolic_peak, refine

BAND_HZ = (100.0, 14_000.0)
PULSE_HALF_S = 5e-4  # the loudspeaker pulse's half-length used as the matched filter
RESOLVED_SPREAD_M = 0.01  # an image's ranges must agree to this (RMS) for its plane to be resolved
SITE_APART_M = 0.1  # channels nearer than this are one piece of evidence (``sites``)
MAX_FITS = 300  # image fits per search (each costs milliseconds; the strongest cells come first)
TRIED_M = 0.1  # a cell whose image is this near one already fitted is the same image
DENSITY_WINDOW_M = 0.25  # half-width of the range window a channel's echo density is counted in
MIN_FRACTION = 0.5  # of the channels that must hear a plane's echo
KIND_TOL_DEG = 15.0


class GeometryError(ValueError):
    """Microphones and source that no plane search can use; the message names the field."""


def check_geometry(mics: np.ndarray, source: np.ndarray) -> None:
    m = np.asarray(mics, dtype=float)
    if m.ndim != 2 or m.shape[1] != 3 or m.shape[0] < 4:
        raise GeometryError(f"mics: must be M x 3 (or configurations x M x 3) with M >= 4, got {m.shape}")
    centred = m - m.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[1] < 1e-3 * max(sv[0], 1e-12):
        raise GeometryError("mics: the microphones are collinear; a plane search needs them spread in two directions")
    pts = np.vstack([m, np.asarray(source, dtype=float)[None]]) - m.mean(axis=0)
    if np.linalg.svd(pts, compute_uv=False)[2] < 1e-3 * sv[0]:
        raise GeometryError(
            "mics: the microphones and the source lie in one plane, which sees |z| only: give mics as "
            "configurations x 4 x 2 in the source's plane (the robot's layout) instead"
        )


def bandpass(rirs: np.ndarray, fs: float) -> np.ndarray:
    hi = min(BAND_HZ[1], 0.45 * fs)
    sos = signal.butter(4, [BAND_HZ[0], hi], btype="band", fs=fs, output="sos")
    return signal.sosfiltfilt(sos, rirs, axis=-1)


@dataclass(frozen=True)
class SourceFit:
    position: np.ndarray  # (3,)
    residual_m: float  # RMS of the direct paths' range residuals, outliers left out
    direct_s: np.ndarray  # each channel's direct-path time
    used: np.ndarray  # bool: channels the fit used
    pulse: np.ndarray  # the loudspeaker's pulse (unit energy), centred


def fit_source(h: np.ndarray, mics: np.ndarray, source: np.ndarray, fs: float, c: float, t0: float) -> SourceFit:
    """The direct paths, aligned to one pulse shape learnt from all channels, and the source they place.

    A real loudspeaker's pulse has several lobes, and the largest sample jumps between them from
    one channel to the next (by up to 5 samples here); cross-correlating every channel with one
    template measures the same point of the pulse on each. The template starts as the strongest
    channel's direct path and becomes the mean of the aligned ones.
    """
    half = int(round(PULSE_HALF_S * fs))
    expect = np.linalg.norm(mics - source, axis=1) / c - t0
    win = int(round(2e-3 * fs))  # the given source may be some centimetres off
    peaks = []
    for k in range(h.shape[0]):
        e = int(round(expect[k] * fs))
        lo = max(e - win, half)
        peaks.append(lo + int(np.argmax(np.abs(h[k, lo : e + win]))))
    ref = int(np.argmax([abs(h[k, p]) for k, p in enumerate(peaks)]))
    tmpl = h[ref, peaks[ref] - half : peaks[ref] + half + 1].copy()
    times = np.zeros(h.shape[0])
    sign = np.ones(h.shape[0])
    for _ in range(3):
        aligned = []
        for k in range(h.shape[0]):
            lo = peaks[k] - half - 8
            seg = h[k, lo : peaks[k] + half + 9]
            xc = np.correlate(seg, tmpl, mode="valid")
            j = int(np.argmax(np.abs(xc)))
            sign[k] = np.sign(xc[j])
            times[k] = (lo + parabolic_peak(np.abs(xc), j) + half) / fs
            jj = lo + j
            aligned.append(sign[k] * h[k, jj : jj + 2 * half + 1])
        tmpl = np.mean(aligned, axis=0)
    toa = times + t0
    used = np.ones(h.shape[0], dtype=bool)
    x = np.asarray(source, dtype=float)
    for _ in range(2):
        x = optimize.least_squares(lambda p, u=used: np.linalg.norm(mics[u] - p, axis=1) - c * toa[u], x).x
        r = np.linalg.norm(mics - x, axis=1) - c * toa
        mad = 1.4826 * float(np.median(np.abs(r - np.median(r))))
        used = np.abs(r - np.median(r)) <= max(3 * mad, 0.005)
        if used.sum() < 4:
            used = np.ones(h.shape[0], dtype=bool)
            break
    res = np.linalg.norm(mics[used] - x, axis=1) - c * toa[used]
    pulse = tmpl / max(float(np.linalg.norm(tmpl)), 1e-300)
    return SourceFit(x, float(np.sqrt(np.mean(res**2))), toa, used, pulse)


def echo_times(
    h: np.ndarray, pulse: np.ndarray, direct_s: np.ndarray, fs: float, t0: float, max_peaks: int = 60
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each channel's echoes after its direct path: (times, strengths), the pulse matched out."""
    half = pulse.size // 2
    out = []
    for k in range(h.shape[0]):
        mf = np.correlate(h[k], pulse, mode="same")  # the loudspeaker's pulse matched: echoes peak sharply
        env = np.abs(mf)
        start = int(round((direct_s[k] - t0) * fs)) + 2 * half
        seg = env[start:]
        if seg.size < 3:
            out.append((np.zeros(0), np.zeros(0)))
            continue
        pk, props = signal.find_peaks(seg, height=0.01 * float(env.max()), distance=max(1, int(round(1e-4 * fs))))
        if pk.size > max_peaks:
            pk = np.sort(pk[np.argsort(props["peak_heights"])[::-1][:max_peaks]])
        idx = pk + start
        # each peak refined on the matched output itself, its sign turned up (an echo may come inverted)
        t = np.array([refine(mf * np.sign(mf[i]), np.array([i]))[0][0] for i in idx]) if idx.size else np.zeros(0)
        out.append((t / fs + t0, env[idx] / float(env.max())))
    return out


def fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = math.pi * (1 + 5**0.5) * i
    r = np.sqrt(1 - z**2)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


@dataclass(frozen=True)
class Plane:
    normal: np.ndarray  # unit, out of the room (from the source towards the plane)
    point: np.ndarray  # the foot of the perpendicular from the source
    offset_m: float  # the plane's distance from the frame's origin along ``normal``
    distance_m: float  # from the source
    spread_m: float  # RMS of the image's range residuals
    support: int  # channels whose echo it explains
    resolved: bool
    kind: str

    def to_dict(self) -> dict[str, object]:
        return {
            "normal": self.normal.tolist(),
            "point": self.point.tolist(),
            "offset_m": self.offset_m,
            "distance_m": self.distance_m,
            "kind": self.kind,
            "resolved": self.resolved,
            "spread_m": self.spread_m,
            "support": self.support,
        }


def kind_of(normal: np.ndarray) -> str:
    """With the frame's z axis up: floor, ceiling, wall (a horizontal normal) or other."""
    tol = math.sin(math.radians(KIND_TOL_DEG))
    if normal[2] < -math.cos(math.radians(KIND_TOL_DEG)):
        return "floor"
    if normal[2] > math.cos(math.radians(KIND_TOL_DEG)):
        return "ceiling"
    return "wall" if abs(normal[2]) < tol else "other"


def _score(
    source: np.ndarray, mics: np.ndarray, echoes: list[np.ndarray], normals: np.ndarray, dist: np.ndarray, tol: float
) -> np.ndarray:
    """How many channels have an echo within ``tol`` (metres of path) of each (normal, distance)'s image."""
    score = np.zeros((normals.shape[0], dist.size))
    for k, e in enumerate(echoes):
        if e.size == 0:
            continue
        img = source[None, None, :] + 2 * dist[None, :, None] * normals[:, None, :]
        r = np.linalg.norm(img - mics[k], axis=2)
        j = np.clip(np.searchsorted(e, r), 1, max(e.size - 1, 1))
        near = np.minimum(np.abs(e[np.minimum(j, e.size - 1)] - r), np.abs(e[j - 1] - r))
        score += near <= tol
    return score


def _cap(n0: np.ndarray, max_deg: float, count: int) -> np.ndarray:
    """Unit normals within ``max_deg`` of ``n0`` (``n0`` first)."""
    sph = fibonacci_sphere(int(count / ((1 - math.cos(math.radians(max_deg))) / 2)))
    return np.vstack([n0, sph[sph @ n0 >= math.cos(math.radians(max_deg))]])


def _fit_image(
    source: np.ndarray, mics: np.ndarray, ranges: list[np.ndarray], n0: np.ndarray, d0: float, tol: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The image near the plane (``n0``, ``d0``) that explains the most channels within ``tol``.

    A fine search around the coarse cell first (normals within 4 degrees, distances within 6 cm),
    then a robust least-squares fit of the image to the echo nearest its prediction at each
    channel: where a channel holds many echoes near the prediction, a plain fit from a coarse
    guess slid to another solution. Returns (image, range residuals, channels within ``tol``).
    """
    normals = _cap(n0, 4.0, 300)
    dist = d0 + np.arange(-0.06, 0.0605, 0.002)
    sc = _score(source, mics, ranges, normals, dist, tol)
    i, j = np.unravel_index(int(np.argmax(sc)), sc.shape)
    img = source + 2 * dist[j] * normals[i]
    picked = np.full(mics.shape[0], np.nan)
    for _ in range(3):
        pred = np.linalg.norm(img - mics, axis=1)
        for k, e in enumerate(ranges):
            if e.size:
                jj = int(np.argmin(np.abs(e - pred[k])))
                picked[k] = e[jj] if abs(e[jj] - pred[k]) <= 2 * tol else np.nan
        ok = np.isfinite(picked)
        if ok.sum() < 4:
            break
        img = optimize.least_squares(
            lambda q, u=ok: np.linalg.norm(mics[u] - q, axis=1) - picked[u], img, loss="soft_l1", f_scale=tol / 2
        ).x
    res = np.linalg.norm(mics - img, axis=1) - np.where(np.isfinite(picked), picked, np.inf)
    return img, res, np.abs(res) <= tol


def sites(mics: np.ndarray, apart_m: float = SITE_APART_M) -> np.ndarray:
    """Each channel's site: channels nearer than ``apart_m`` to one another share one.

    Two capsules a few centimetres apart hear the same echoes shifted by less than that:
    an image that matches one by chance matches the other far more often than chance
    would say, so together they are one piece of evidence, not two.
    """
    label = np.full(mics.shape[0], -1)
    n = 0
    for k in range(mics.shape[0]):
        if label[k] < 0:
            near = (label < 0) & (np.linalg.norm(mics - mics[k], axis=1) < apart_m)
            label[near] = n
            n += 1
    return label


def chance_tail(
    ranges: list[np.ndarray], predicted: np.ndarray, used: np.ndarray, site: np.ndarray, tol: float
) -> float:
    """The chance that an arbitrary image explains as many sites as this one does.

    Each channel's chance of an echo within ``tol`` of its predicted range comes from its
    echoes' density around that range (echoes crowd early: a density over the whole
    response understates it there); a site's chance is its channels' together (a union
    bound), and the tail is the Poisson-binomial one over the sites.
    """
    n_sites = int(site.max()) + 1
    p_site = np.zeros(n_sites)
    hit = np.zeros(n_sites, dtype=bool)
    for k, e in enumerate(ranges):
        near = int(np.sum(np.abs(e - predicted[k]) <= DENSITY_WINDOW_M)) if e.size else 0
        p_site[site[k]] += 1.0 - math.exp(-near / (2 * DENSITY_WINDOW_M) * 2 * tol)
        hit[site[k]] |= bool(used[k])
    dist = np.zeros(n_sites + 1)
    dist[0] = 1.0
    for q in np.minimum(p_site, 1.0):
        dist[1:] = dist[1:] * (1 - q) + dist[:-1] * q
        dist[0] *= 1 - q
    return float(dist[int(hit.sum()) :].sum())


def find_planes(
    source: np.ndarray,
    mics: np.ndarray,
    echo_ranges: list[np.ndarray],
    max_distance_m: float,
    tol_m: float = 0.01,
) -> list[Plane]:
    """Planes whose images explain echoes at ``MIN_FRACTION`` of the channels, nearest first, higher orders dropped.

    A plane is ``resolved`` only if its image's ranges agree within ``RESOLVED_SPREAD_M`` and
    so many sites hear it that chance cannot: the tail of its support at the channels' echo
    density (``chance_tail``), times the number of planes searched, must stay below 1 %.
    """
    n_ch = mics.shape[0]
    need = max(4, int(math.ceil(MIN_FRACTION * n_ch)))
    normals = fibonacci_sphere(6000)
    dist = np.arange(0.2, max_distance_m, 0.01)
    coarse_tol = max(3 * tol_m, 0.03)
    score = np.vstack(
        [_score(source, mics, echo_ranges, normals[i : i + 500], dist, coarse_tol) for i in range(0, len(normals), 500)]
    )
    site = sites(mics)
    searched = normals.shape[0] * dist.size
    # every cell that enough channels hear, best first and, among equals, nearest first (a
    # direction's first-order image is nearer than the higher orders behind it); a strong plane
    # lights many cells around it, so cells near an image already fitted are passed over
    cells = np.flatnonzero(score >= need)
    cells = cells[np.lexsort((dist[cells % dist.size], -score.flat[cells]))]
    found: list[Plane] = []
    tried: dict[tuple[int, ...], list[np.ndarray]] = {}
    fits = 0
    for flat in cells:
        if fits >= MAX_FITS:
            break
        i, j = np.unravel_index(flat, score.shape)
        guess = source + 2 * dist[j] * normals[i]
        key = np.floor(guess / TRIED_M).astype(int)
        near = [t for dk in np.ndindex(3, 3, 3) for t in tried.get(tuple(key + np.array(dk) - 1), [])]
        if any(np.linalg.norm(guess - t) < TRIED_M for t in near):
            continue
        tried.setdefault(tuple(key), []).append(guess)
        fits += 1
        img, res, used = _fit_image(source, mics, echo_ranges, normals[i], float(dist[j]), tol_m)
        support = int(used.sum())
        if support < need:
            continue
        half = (img - source) / 2
        d = float(np.linalg.norm(half))
        n = half / d
        foot = source + half
        spread = float(np.sqrt(np.mean(res[used] ** 2)))
        predicted = np.linalg.norm(img - mics, axis=1)
        significant = chance_tail(echo_ranges, predicted, used, site, tol_m) * searched < 0.01
        resolved = spread <= RESOLVED_SPREAD_M and significant
        found.append(Plane(n, foot, float(n @ foot), d, spread, support, resolved, kind_of(n)))
    found = _merged(found)
    found.sort(key=lambda p: p.distance_m)
    return _first_order(found, source, mics)


def _merged(planes: list[Plane], angle_deg: float = 5.0, offset_m: float = 0.05) -> list[Plane]:
    """One plane where several fits found it: the one that explains the most channels, then the tightest."""
    out: list[Plane] = []
    for p in sorted(planes, key=lambda q: (-q.support, q.spread_m)):
        same = any(
            float(p.normal @ q.normal) > math.cos(math.radians(angle_deg))
            and abs(p.distance_m - q.distance_m) < offset_m
            for q in out
        )
        if not same:
            out.append(p)
    return out


def _first_order(planes: list[Plane], source: np.ndarray, mics: np.ndarray, margin_m: float = 0.02) -> list[Plane]:
    """Drop the bisectors of higher-order images: their reflection points lie beyond a nearer plane."""
    kept: list[Plane] = []
    for p in planes:
        img = 2 * p.point - source
        d = mics - img
        denom = d @ p.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((p.point - img) @ p.normal) / denom
        refl = img + t[:, None] * d
        if any(np.any(refl @ q.normal - q.offset_m > margin_m) for q in kept if q.resolved):
            continue
        kept.append(p)
    return kept


def locate_planes(
    rirs: np.ndarray, mics: np.ndarray, source: np.ndarray, fs: float, c: float, t0: float = 0.0
) -> tuple[SourceFit, list[Plane], list[Scored]]:
    """``roomhear locate``'s general case: the source as the direct paths place it, the planes, and the
    gravity prior's scored floor, ceiling and wall candidates (``estimation.gravity``).

    Two detectors, each with its own rule for ``resolved``: planes of any orientation from the
    echoes each channel picks (above), and horizontal and vertical planes scored over every channel
    at once. A gravity plane that is resolved joins the planes (unless one resolved there already):
    on measured RIRs it is the one that finds the floor and the ceiling, whose echoes no channel picks.
    """
    check_geometry(mics, source)
    h = bandpass(rirs, fs)
    src = fit_source(h, mics, source, fs, c, t0)
    echoes = echo_times(h, src.pulse, src.direct_s, fs, t0)
    ranges = [c * t for t, _ in echoes]
    reach = c * (rirs.shape[-1] / fs + t0) / 2
    planes = find_planes(src.position, mics, ranges, min(reach, 15.0))
    shifted = h if t0 == 0 else np.roll(h, int(round(t0 * fs)), axis=-1)  # sample 0 at the emission
    scored = gravity_planes(shifted, mics, src.position, src.direct_s, fs, c)
    for g in scored:
        same = any(
            p.resolved
            and float(p.normal @ g.normal) > math.cos(math.radians(5.0))
            and abs(p.distance_m - g.distance_m) < 0.05
            for p in planes
        )
        if g.resolved and not same:
            planes.append(
                Plane(g.normal, g.point, float(g.normal @ g.point), g.distance_m, 0.0, g.support, True, g.kind)
            )
    planes.sort(key=lambda p: p.distance_m)
    return src, planes, scored
