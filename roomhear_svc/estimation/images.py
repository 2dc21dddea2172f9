"""Common image sources of one arm configuration: trilateration of TOA triples.

Frame: the robot at the stop, source at the origin, metres. For one TOA from
each of microphones 1-3 the paper's linearised system ``M I = b`` gives a
candidate image; microphone 4 verifies it (a picked TOA must lie where the
candidate predicts), then the other triples of the four ranges must agree, and
a Gauss-Newton fit on all four ranges gives the final position. Everything is
vectorised over TOA combinations: 20 peaks per RIR is 8000 triples, pruned
first by the triangle inequality between microphone pairs.

In a 3D room (``three_d``) an image at (x, y, z) relative to the array's plane is
seen through |z| only: subtracting two microphones' range equations cancels z^2,
so the same linear system gives (x, y) exactly for any image, and z^2 follows from
the ranges. The fit is then over (x, y, z^2), never a 2D fit of an out-of-plane
echo (it would pull the echo onto a false in-plane point).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np


@dataclass(frozen=True)
class TrilaterationParams:
    """Tolerances in metres of path length."""

    range_tol_m: float = 0.003  # a range must agree with the candidate to this
    # The checks before the least-squares fit, when TOAs or microphone positions scatter: the
    # linear triple solution's error grows with the range (it squares the ranges), so a true image
    # 10 m away can miss range_tol by centimetres before the fit brings it back. None: range_tol_m.
    prefilter_tol_m: float | None = None
    triple_tol_m: float = 0.05  # triple solutions of one 4-tuple must agree to this (plus 1 % of range)
    min_wall_margin_m: float = 0.02  # a wall must lie beyond the microphones by this


@dataclass(frozen=True)
class Candidates:
    """Image-source candidates of one configuration: plan positions (N, 2), fit residual RMS (m) and,
    in 3D, each one's height |z| above or below the array's plane (zeros in the flat world)."""

    positions: np.ndarray
    residual_m: np.ndarray
    ranges_m: np.ndarray  # (N, 4) the picked path lengths used
    heights_m: np.ndarray | None = None

    @property
    def z_m(self) -> np.ndarray:
        return self.heights_m if self.heights_m is not None else np.zeros(self.positions.shape[0])

    @staticmethod
    def empty() -> Candidates:
        return Candidates(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 4)), np.zeros(0))


def solve_triple(mics: np.ndarray, ranges: np.ndarray) -> np.ndarray:
    """The paper's linear system for three microphones: rows of ``ranges`` (N, 3) -> points (N, 2).

    M = [(M1 - M2)^T; (M2 - M3)^T],
    b = 0.5 [|M1|^2 - |M2|^2 - r1^2 + r2^2; |M2|^2 - |M3|^2 - r2^2 + r3^2].
    """
    m1, m2, m3 = mics
    a = np.array([m1 - m2, m2 - m3])
    sq = np.sum(mics**2, axis=1)
    r2 = ranges**2
    b = 0.5 * np.stack([sq[0] - sq[1] - r2[:, 0] + r2[:, 1], sq[1] - sq[2] - r2[:, 1] + r2[:, 2]], axis=1)
    return np.linalg.solve(a, b.T).T


def gauss_newton(mics: np.ndarray, ranges: np.ndarray, start: np.ndarray, iterations: int = 4) -> np.ndarray:
    """Least-squares point for range rows (N, K) from microphones (K, 2), vectorised over N."""
    p = start.copy()
    for _ in range(iterations):
        diff = p[:, None, :] - mics[None, :, :]
        dist = np.maximum(np.linalg.norm(diff, axis=2), 1e-9)
        jac = diff / dist[..., None]  # (N, K, 2)
        res = dist - ranges
        jtj = np.einsum("nki,nkj->nij", jac, jac)
        jtr = np.einsum("nki,nk->ni", jac, res)
        ok = np.abs(np.linalg.det(jtj)) > 1e-12
        step = np.zeros_like(p)
        step[ok] = np.linalg.solve(jtj[ok], jtr[ok][..., None])[..., 0]
        p = p - step
    return p


def gauss_newton_3d(mics: np.ndarray, ranges: np.ndarray, start: np.ndarray, iterations: int = 5) -> np.ndarray:
    """Least-squares (x, y, w = z^2) for range rows (N, K) from planar microphones (K, 2): ``r = sqrt(|p - m|^2 + w)``.

    ``w`` rather than |z|: the range's derivative in |z| vanishes in the plane, its derivative
    in ``w`` (``1 / 2r``) does not. ``w`` is kept >= 0.
    """
    q = start.copy()
    for _ in range(iterations):
        diff = q[:, None, :2] - mics[None, :, :]
        dist = np.sqrt(np.maximum(np.sum(diff**2, axis=2) + q[:, None, 2], 1e-18))
        jac = np.concatenate([diff / dist[..., None], (0.5 / dist)[..., None]], axis=2)  # (N, K, 3)
        res = dist - ranges
        jtj = np.einsum("nki,nkj->nij", jac, jac)
        jtr = np.einsum("nki,nk->ni", jac, res)
        ok = np.abs(np.linalg.det(jtj)) > 1e-18
        step = np.zeros_like(q)
        step[ok] = np.linalg.solve(jtj[ok], jtr[ok][..., None])[..., 0]
        q = q - step
        q[:, 2] = np.maximum(q[:, 2], 0.0)
    return q


VERTICAL_XY_M = 0.05  # a candidate this near the source in plan is the floor's or the ceiling's family


def common_images(
    ranges: list[np.ndarray], mics: np.ndarray, params: TrilaterationParams | None = None, three_d: bool = False
) -> Candidates:
    """Candidates from the path lengths ``c * TOA`` (direct path removed) picked at four microphones."""
    if three_d:
        return _common_images_3d(ranges, mics, params or TrilaterationParams())
    prm = params or TrilaterationParams()
    mics = np.asarray(mics, dtype=float)
    got = _triples(ranges, mics, prm.range_tol_m)
    if got is None:
        return Candidates.empty()
    r, tri, pts = got
    # the linear system only uses range differences: the absolute range must hold too
    pre = prm.range_tol_m if prm.prefilter_tol_m is None else prm.prefilter_tol_m
    ok = np.abs(np.linalg.norm(pts - mics[0], axis=1) - tri[:, 0]) <= pre
    pts, tri = pts[ok], tri[ok]
    if pts.shape[0] == 0:
        return Candidates.empty()
    # the fourth microphone verifies: a picked range where the candidate predicts one
    pred = np.linalg.norm(pts - mics[3], axis=1)
    j = np.clip(np.searchsorted(r[3], pred), 1, r[3].size - 1) if r[3].size > 1 else np.zeros(pred.size, int)
    near = np.where(np.abs(r[3][j] - pred) < np.abs(r[3][np.maximum(j - 1, 0)] - pred), j, np.maximum(j - 1, 0))
    r4 = r[3][near]
    ok = np.abs(r4 - pred) <= pre
    pts, quad = pts[ok], np.column_stack([tri[ok], r4[ok]])
    if pts.shape[0] == 0:
        return Candidates.empty()
    # the other triples must agree with the first
    sols = [pts]
    for idx in combinations(range(4), 3):
        if idx != (0, 1, 2):
            sols.append(solve_triple(mics[list(idx)], quad[:, list(idx)]))
    spread = np.max(np.linalg.norm(np.stack(sols) - pts[None], axis=2), axis=0)
    ok = spread <= prm.triple_tol_m + 0.01 * np.linalg.norm(pts, axis=1)
    pts, quad = pts[ok], quad[ok]
    fit = gauss_newton(mics, quad, pts)
    res = np.sqrt(np.mean((np.linalg.norm(fit[:, None] - mics[None], axis=2) - quad) ** 2, axis=1))
    reach = np.max(np.linalg.norm(mics, axis=1))
    ok = (res <= prm.range_tol_m) & (np.linalg.norm(fit, axis=1) / 2 > reach + prm.min_wall_margin_m)
    return Candidates(fit[ok], res[ok], quad[ok])


def _triples(
    ranges: list[np.ndarray], mics: np.ndarray, tol: float
) -> tuple[list[np.ndarray], np.ndarray, np.ndarray] | None:
    """Each microphone's ranges sorted; the triples of them (one per microphone 1-3) that the triangle
    inequality allows (``|r_i - r_j| <= |M_i - M_j|`` for any point, in the plane or out of it); and
    the (x, y) the linear system gives each. None where none is left."""
    r = [np.sort(np.asarray(x, dtype=float)) for x in ranges]
    if any(x.size == 0 for x in r):
        return None
    sep = np.linalg.norm(mics[:, None] - mics[None, :], axis=2) + tol
    i0, i1 = np.nonzero(np.abs(r[0][:, None] - r[1][None, :]) <= sep[0, 1])
    if i0.size == 0:
        return None
    ok2 = (np.abs(r[1][i1][:, None] - r[2][None, :]) <= sep[1, 2]) & (
        np.abs(r[0][i0][:, None] - r[2][None, :]) <= sep[0, 2]
    )
    p, i2 = np.nonzero(ok2)
    if p.size == 0:
        return None
    tri = np.stack([r[0][i0[p]], r[1][i1[p]], r[2][i2]], axis=1)
    return r, tri, solve_triple(mics[:3], tri)


def _common_images_3d(ranges: list[np.ndarray], mics: np.ndarray, prm: TrilaterationParams) -> Candidates:
    mics = np.asarray(mics, dtype=float)
    got = _triples(ranges, mics, prm.range_tol_m)
    if got is None:
        return Candidates.empty()
    r, tri, pts = got
    pre = prm.range_tol_m if prm.prefilter_tol_m is None else prm.prefilter_tol_m
    # z^2 from the first microphone; the plan distance may exceed the range only by the tolerance
    w = tri[:, 0] ** 2 - np.sum((pts - mics[0]) ** 2, axis=1)
    ok = w >= -2.0 * tri[:, 0] * pre
    pts, tri, w = pts[ok], tri[ok], np.maximum(w[ok], 0.0)
    if pts.shape[0] == 0:
        return Candidates.empty()
    pred = np.sqrt(np.sum((pts - mics[3]) ** 2, axis=1) + w)
    j = np.clip(np.searchsorted(r[3], pred), 1, r[3].size - 1) if r[3].size > 1 else np.zeros(pred.size, int)
    near = np.where(np.abs(r[3][j] - pred) < np.abs(r[3][np.maximum(j - 1, 0)] - pred), j, np.maximum(j - 1, 0))
    r4 = r[3][near]
    ok = np.abs(r4 - pred) <= pre
    pts, w, quad = pts[ok], w[ok], np.column_stack([tri[ok], r4[ok]])
    if pts.shape[0] == 0:
        return Candidates.empty()
    sols = [pts]
    for idx in combinations(range(4), 3):
        if idx != (0, 1, 2):
            sols.append(solve_triple(mics[list(idx)], quad[:, list(idx)]))
    reach3 = np.sqrt(np.sum(pts**2, axis=1) + w)
    spread = np.max(np.linalg.norm(np.stack(sols) - pts[None], axis=2), axis=0)
    ok = spread <= prm.triple_tol_m + 0.01 * reach3
    pts, w, quad = pts[ok], w[ok], quad[ok]
    fit = gauss_newton_3d(mics, quad, np.column_stack([pts, w]))
    d = np.sqrt(np.sum((fit[:, None, :2] - mics[None]) ** 2, axis=2) + fit[:, None, 2])
    res = np.sqrt(np.mean((d - quad) ** 2, axis=1))
    reach = np.max(np.linalg.norm(mics, axis=1))
    plan = np.linalg.norm(fit[:, :2], axis=1)
    z = np.sqrt(fit[:, 2])
    # a wall lies beyond the microphones in plan; the floor's and the ceiling's family sits over the source
    beyond = (plan / 2 > reach + prm.min_wall_margin_m) | ((plan < VERTICAL_XY_M) & (z / 2 > prm.min_wall_margin_m))
    ok = (res <= prm.range_tol_m) & beyond
    return Candidates(fit[ok, :2], res[ok], quad[ok], z[ok])
