"""One stop: TOAs of every configuration -> pooled image candidates -> clusters -> wall candidates."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from roomhear_svc.estimation.clusters import Cluster, cluster
from roomhear_svc.estimation.images import Candidates, TrilaterationParams, common_images
from roomhear_svc.estimation.toa import pick
from roomhear_svc.estimation.walls import Wall, reflective_point_ok, wall_from_image


@dataclass(frozen=True)
class StopParams:
    c_m_s: float = 343.0
    max_peaks: int = 20
    rel_threshold: float = 0.01
    trilateration: TrilaterationParams = field(default_factory=TrilaterationParams)
    cluster_radius_m: float = 0.02
    min_support: int = 3  # configurations a cluster needs to count at all
    support_frac: float = 0.5  # ... and this fraction of the best-supported cluster's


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
        arr = pick(rirs[m], fs, max_peaks=prm.max_peaks, t_min_s=max(t_min, 0.0), rel_threshold=prm.rel_threshold)
        out.append((arr.toa_s + t0_s) * prm.c_m_s)
    return out


def configuration(
    rirs: np.ndarray, mics: np.ndarray, fs: float, prm: StopParams, t0_s: float = 0.0
) -> ConfigCandidates:
    ranges = echo_ranges(rirs, mics, fs, t0_s, prm)
    return ConfigCandidates(np.asarray(mics, dtype=float), common_images(ranges, mics, prm.trilateration))


@dataclass(frozen=True)
class StopAnalysis:
    """Everything one stop saw, in the robot frame at that stop (source at the origin)."""

    configs: list[ConfigCandidates]
    points: np.ndarray  # pooled candidates (N, 2)
    config_ids: np.ndarray  # which configuration each came from
    clusters: list[Cluster]  # largest support first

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
    return StopAnalysis(configs, points, config_ids, cluster(points, config_ids, prm.cluster_radius_m))


def first_order_candidates(
    stop: StopAnalysis, prm: StopParams, known: list[Wall] | None = None
) -> list[tuple[Cluster, Wall]]:
    """Strong clusters in the paper's order (nearest first) that pass the reflective-point test
    against the known walls and the walls of the candidates accepted before them. Robot frame."""
    walls = list(known or [])
    out: list[tuple[Cluster, Wall]] = []
    origin = np.zeros(2)
    for c in stop.strong(prm):
        if not reflective_point_ok(c.position, stop.mics_of(c), origin, walls):
            continue
        w = wall_from_image(c.position, origin, spread=c.spread_m / 2, support=c.support)
        out.append((c, w))
        walls.append(w)
    return out
