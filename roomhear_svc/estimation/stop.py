"""One stop: TOAs of every configuration -> pooled image candidates -> clusters -> wall candidates.

In a 3D room (``StopParams.space == "3d"``) every candidate carries its |z|. The
candidates over the source in plan are the floor's and the ceiling's family:
their |z| levels give the floor and ceiling distances (``Vertical``; which is
the floor, the rig's nominal microphone height decides). The others are
clustered in (x, y) alone, a wall's image heard in plane and through the floor
or the ceiling falling in one cluster; a member whose |z| is not in the family
the floor and ceiling allow (0, 2 floor, 2 ceiling, 2 H, ...) is dropped, and
a cluster left with none is no wall.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from roomhear_svc.estimation.clusters import Cluster, cluster
from roomhear_svc.estimation.floorplan import Stretch
from roomhear_svc.estimation.images import VERTICAL_XY_M, Candidates, TrilaterationParams, common_images
from roomhear_svc.estimation.toa import pick
from roomhear_svc.estimation.walls import Wall, approx_equal, reflection_points, reflective_point_ok, wall_from_image


@dataclass(frozen=True)
class StopParams:
    c_m_s: float = 343.0
    max_peaks: int = 20
    rel_threshold: float = 0.01
    trilateration: TrilaterationParams = field(default_factory=TrilaterationParams)
    cluster_radius_m: float = 0.02
    min_support: int = 3  # configurations a cluster needs to count at all
    support_frac: float = 0.5  # ... and this fraction of the best-supported cluster's
    space: str = "plane"  # "plane": the flat world; "3d": a room with a floor and a ceiling
    mic_height_m: float = 0.5  # the rig's nominal height of the array above the floor (3d): tells floor from ceiling
    sidelobes: np.ndarray | None = field(default=None, compare=False)  # equalised RIRs' (Transducer.sidelobes)


@dataclass(frozen=True)
class ConfigCandidates:
    """Candidates of one arm configuration, with the microphone positions that produced them."""

    mics: np.ndarray  # (4, 2) robot frame, source at origin
    candidates: Candidates


def echo_ranges(rirs: np.ndarray, mics: np.ndarray, fs: float, t0_s: float, prm: StopParams) -> list[np.ndarray]:
    """Path lengths ``c * TOA`` of the echoes of each RIR (the direct path and anything before it excluded)."""
    out = []
    for m in range(rirs.shape[0]):
        direct_s = float(np.linalg.norm(mics[m])) / prm.c_m_s
        t_min = direct_s + 0.1 / prm.c_m_s - t0_s
        arr = pick(
            rirs[m],
            fs,
            max_peaks=prm.max_peaks,
            t_min_s=max(t_min, 0.0),
            rel_threshold=prm.rel_threshold,
            sidelobes=prm.sidelobes,
        )
        out.append((arr.toa_s + t0_s) * prm.c_m_s)
    return out


def configuration(
    rirs: np.ndarray, mics: np.ndarray, fs: float, prm: StopParams, t0_s: float = 0.0
) -> ConfigCandidates:
    ranges = echo_ranges(rirs, mics, fs, t0_s, prm)
    cands = common_images(ranges, mics, prm.trilateration, three_d=prm.space == "3d")
    return ConfigCandidates(np.asarray(mics, dtype=float), cands)


@dataclass(frozen=True)
class Vertical:
    """The floor and the ceiling as one stop hears them: distances below and above the array's plane."""

    floor_m: float
    ceiling_m: float
    spread_m: float  # RMS scatter of the two levels' candidates about their centres (|z| / 2)
    support: int  # configurations that heard both
    ambiguous: bool = False  # one level twice the other: the ceiling as far as the floor, or twice: not claimed

    @property
    def height_m(self) -> float:
        return self.floor_m + self.ceiling_m

    def family(self, orders: int = 4) -> np.ndarray:
        """The |z| an image may have in this room: 2kH and |2kH +- 2 floor| (k = 0 .. orders)."""
        h, f = self.height_m, self.floor_m
        k = np.arange(orders + 1)
        return np.unique(np.abs(np.concatenate([2 * k * h, 2 * k * h - 2 * f, 2 * k * h + 2 * f])))


LEVEL_RADIUS_M = 0.01  # candidates' |z| this close are one level
MIN_ROOM_HEIGHT_M = 2.2  # the prior on a room: no lower (a door is 2.0-2.1 m): it tells H from 1.5 H


def _levels(z: np.ndarray, ids: np.ndarray) -> list[tuple[float, float, int]]:
    """1-D clusters of |z|: (centre, RMS spread, configurations), lowest first."""
    if z.size == 0:
        return []
    order = np.argsort(z)
    zs, cs = z[order], ids[order]
    cuts = np.flatnonzero(np.diff(zs) > LEVEL_RADIUS_M) + 1
    out = []
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, zs.size], strict=True):
        c = float(np.median(zs[a:b]))
        out.append((c, float(np.sqrt(np.mean((zs[a:b] - c) ** 2))), int(np.unique(cs[a:b]).size)))
    return out


def vertical_of(z: np.ndarray, ids: np.ndarray, prm: StopParams) -> Vertical | None:
    """Floor and ceiling from the |z| of the candidates over the source, None unless both are heard.

    The floor's level (2 floor) is the well-heard one nearest twice the rig's nominal height (the
    robot stands on the floor); the ceiling's is the level, among all heard by ``min_support``
    configurations, whose family (2 floor, 2 ceiling, 2 H, 2 H + 2 floor, 2 H + 2 ceiling) the
    candidates support best. 2 H is two images at one |z| (floor-ceiling and ceiling-floor), so it
    is often heard more than the ceiling itself: picked by support alone it would pass for the
    ceiling, and the room would come out one array height too high.
    """
    lv = _levels(z, ids)
    if not lv:
        return None
    best = max(n for _, _, n in lv)
    strong = [v for v in lv if v[2] >= max(prm.min_support, prm.support_frac * best)]
    if not strong:
        return None
    f2, fs, nf = min(strong, key=lambda v: abs(v[0] - 2 * prm.mic_height_m))
    centres = np.array([c for c, _, _ in lv])
    counts = np.array([n for _, _, n in lv])

    def score(c2: float) -> int:
        fam = np.array([f2, c2, f2 + c2, 2 * f2 + c2, f2 + 2 * c2])
        near = np.min(np.abs(centres[:, None] - fam[None, :]), axis=1) <= 0.01 + 0.002 * centres
        return int(counts[near].sum())

    heard = [v for v in lv if v[2] >= prm.min_support]
    others = [v for v in heard if v[0] > 2 * VERTICAL_XY_M and abs(v[0] - f2) > 0.02] or [(f2, fs, nf)]
    c2, cs, nc = max(others, key=lambda v: (score(v[0]), -v[0]))
    if abs(c2 - f2) <= 0.02 and score(c2) <= nf:  # one level alone: no ceiling heard
        return None
    # One level twice the other: the floor and the ceiling equally far (the array at mid-height) give
    # the very same family (every multiple of the nearer level, 2 H = two images at one |z|) as a
    # ceiling twice as far: the height is H or 1.5 H, and no |z| can tell. The family still sorts the
    # walls' echoes (it is the same either way). Only the prior that a room is at least
    # MIN_ROOM_HEIGHT_M high tells them apart: where mid-height would make it lower, the farther
    # ceiling it is; otherwise the ceiling and the height are not claimed (a source at mid-height of a
    # 3 m room came out 4.5 m high).
    lo, hi = sorted((f2, c2))
    ambiguous = abs(hi - 2 * lo) <= 0.01 + 0.002 * hi and lo >= MIN_ROOM_HEIGHT_M
    # 2 H = 2 floor + 2 ceiling is two images at one |z|, as loud as the ceiling's own: unheard, the level
    # taken for the ceiling may be 2 H itself (the ceiling's echo lost among the walls'), and the height
    # is not resolved rather than one array height too high.
    near_2h = np.abs(centres - (f2 + c2)) <= 0.01 + 0.002 * (f2 + c2)
    if not ambiguous and int(counts[near_2h].sum()) < 0.5 * nc:  # ambiguous: 2 H is one of the two already
        return None
    return Vertical(f2 / 2, c2 / 2, float(np.hypot(fs, cs)) / 2, min(nf, nc), ambiguous)


def _in_family(z: np.ndarray, family: np.ndarray) -> np.ndarray:
    """Within 1 cm + 0.2 % of a family level. |z| comes from z^2, whose error shrinks as 1 / |z|: a
    millimetre of range at 5 m is about a millimetre of |z|. Wider, chance coincidences pass for walls
    seen through the floor in noisy rooms, and the planner chases them."""
    return np.min(np.abs(z[:, None] - family[None, :]), axis=1) <= 0.01 + 0.002 * z


@dataclass(frozen=True)
class StopAnalysis:
    """Everything one stop saw, in the robot frame at that stop (source at the origin)."""

    configs: list[ConfigCandidates]
    points: np.ndarray  # pooled candidates (N, 2)
    config_ids: np.ndarray  # which configuration each came from
    clusters: list[Cluster]  # largest support first
    heights: np.ndarray | None = None  # pooled |z| (3d)
    vertical: Vertical | None = None  # the floor and the ceiling (3d, when heard)

    def strong(self, prm: StopParams) -> list[Cluster]:
        """Clusters with enough support, nearest first: "the biggest clusters closest to the source"."""
        if not self.clusters:
            return []
        best = self.clusters[0].support
        keep = [c for c in self.clusters if c.support >= max(prm.min_support, prm.support_frac * best)]
        return sorted(keep, key=lambda c: c.distance_m)

    def mics_of(self, c: Cluster) -> np.ndarray:
        return self.configs[int(self.config_ids[c.members[0]])].mics


def analyse(configs: list[ConfigCandidates], prm: StopParams) -> StopAnalysis:
    pts = [c.candidates.positions for c in configs]
    ids = [np.full(p.shape[0], k) for k, p in enumerate(pts)]
    points = np.concatenate(pts) if pts else np.zeros((0, 2))
    config_ids = np.concatenate(ids) if ids else np.zeros(0, int)
    if prm.space != "3d":
        return StopAnalysis(configs, points, config_ids, cluster(points, config_ids, prm.cluster_radius_m))
    z = np.concatenate([c.candidates.z_m for c in configs]) if configs else np.zeros(0)
    over = np.linalg.norm(points, axis=1) < VERTICAL_XY_M
    vert = vertical_of(z[over], config_ids[over], prm)
    family = vert.family() if vert is not None else np.zeros(1)
    keep = np.flatnonzero(~over & _in_family(z, family))  # an echo the floor and ceiling cannot explain: no wall
    clusters = [
        Cluster(c.position, c.spread_m, c.support, keep[c.members])
        for c in cluster(points[keep], config_ids[keep], prm.cluster_radius_m)
    ]
    return StopAnalysis(configs, points, config_ids, clusters, z, vert)


SELF_ANGLE_RAD, SELF_OFFSET_M = math.radians(2.0), 0.05  # a candidate this near a known wall is that wall


def first_order_candidates(
    stop: StopAnalysis, prm: StopParams, known: list[Wall] | None = None, where: list[list[Stretch]] | None = None
) -> list[tuple[Cluster, Wall]]:
    """Strong clusters in the paper's order (nearest first) that pass the reflective-point test
    against the known walls and the walls of the candidates accepted before them. Robot frame.

    A known wall is not held against its own echo heard again: its reflection points lie on it,
    and the map's estimate may be a centimetre nearer than this stop's view (drift, the speed of
    sound), which put them "beyond" it and threw the echo away (in noisy rooms, half the time).
    ``where`` (robot frame, one list per known wall, ``estimation.floorplan.stretches``): where each
    known wall stands on its line, on a floor plan; an echo whose paths cross a known wall's line
    elsewhere is not held against it (an L's other arm, heard past the reflex corner).
    """
    walls = list(known or [])
    stands = dict(zip(map(id, walls), where, strict=True)) if where is not None else {}
    out: list[tuple[Cluster, Wall]] = []
    origin = np.zeros(2)
    for c in stop.strong(prm):
        w = wall_from_image(c.position, origin, spread=c.spread_m / 2, support=c.support)
        others = [k for k in walls if not approx_equal(k, w, SELF_ANGLE_RAD, SELF_OFFSET_M)]
        if stands:
            pts = reflection_points(c.position, stop.mics_of(c), origin)
            others = [
                k for k in others if id(k) not in stands or any(s.blocks(origin, q) for s in stands[id(k)] for q in pts)
            ]
        if not reflective_point_ok(c.position, stop.mics_of(c), origin, others):
            continue
        out.append((c, w))
        walls.append(w)
    return out


def pooled_vertical(stops: list[StopAnalysis], prm: StopParams) -> Vertical | None:
    """``vertical_of`` over the floor-and-ceiling candidates of many scans: the floor is flat and the
    array level, so every stop hears the same two distances, and pooling them outvotes one scan's miss."""
    zs, ids, base = [], [], 0
    for st in stops:
        if st.heights is None:
            continue
        over = np.linalg.norm(st.points, axis=1) < VERTICAL_XY_M
        zs.append(st.heights[over])
        ids.append(st.config_ids[over] + base)
        base += len(st.configs)
    if not zs:
        return None
    return vertical_of(np.concatenate(zs), np.concatenate(ids), prm)
