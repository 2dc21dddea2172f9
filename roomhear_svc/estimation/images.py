"""Common image sources of one arm configuration: trilateration of TOA triples.

Frame: the robot at the stop, source at the origin, metres. For one TOA from
each of microphones 1-3 the paper's linearised system ``M I = b`` gives a
candidate image; microphone 4 verifies it (a picked TOA must lie where the
candidate predicts), then the other triples of the four ranges must agree, and
a Gauss-Newton fit on all four ranges gives the final position. Everything is
vectorised over TOA combinations: 20 peaks per RIR is 8000 triples, pruned
first by the triangle inequality between microphone pairs.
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
    """Image-source candidates of one configuration: positions (N, 2) and fit residual RMS (m)."""

    positions: np.ndarray
    residual_m: np.ndarray
    ranges_m: np.ndarray  # (N, 4) the picked path lengths used

    @staticmethod
    def empty() -> Candidates:
        return Candidates(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 4)))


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


def common_images(ranges: list[np.ndarray], mics: np.ndarray, params: TrilaterationParams | None = None) -> Candidates:
    """Candidates from the path lengths ``c * TOA`` (direct path removed) picked at four microphones."""
    prm = params or TrilaterationParams()
    mics = np.asarray(mics, dtype=float)
    r = [np.sort(np.asarray(x, dtype=float)) for x in ranges]
    if any(x.size == 0 for x in r):
        return Candidates.empty()
    sep = np.linalg.norm(mics[:, None] - mics[None, :], axis=2) + prm.range_tol_m
    # triangle inequality: |r_i - r_j| <= |M_i - M_j| for any point
    i0, i1 = np.nonzero(np.abs(r[0][:, None] - r[1][None, :]) <= sep[0, 1])
    if i0.size == 0:
        return Candidates.empty()
    ok2 = (np.abs(r[1][i1][:, None] - r[2][None, :]) <= sep[1, 2]) & (
        np.abs(r[0][i0][:, None] - r[2][None, :]) <= sep[0, 2]
    )
    p, i2 = np.nonzero(ok2)
    if p.size == 0:
        return Candidates.empty()
    tri = np.stack([r[0][i0[p]], r[1][i1[p]], r[2][i2]], axis=1)
    pts = solve_triple(mics[:3], tri)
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
