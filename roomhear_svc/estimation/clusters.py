"""Clustering image candidates pooled over arm configurations.

A true image stays put while the arms turn (the source does not move), so its
candidates from many configurations fall within millimetres of each other;
spurious ones scatter. Single-linkage nearest-neighbour clustering within a
radius, support counted in distinct configurations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class Cluster:
    """A group of candidates: robust centre (median), spread (RMS distance from it), support."""

    position: np.ndarray
    spread_m: float
    support: int  # distinct configurations that contributed
    members: np.ndarray  # indices into the pooled candidates

    @property
    def distance_m(self) -> float:
        return float(np.linalg.norm(self.position))


def cluster(points: np.ndarray, config_ids: np.ndarray, radius_m: float = 0.02) -> list[Cluster]:
    """Clusters of ``points`` (N, 2) linked within ``radius_m``, largest support first then nearest."""
    pts = np.asarray(points, dtype=float)
    if pts.shape[0] == 0:
        return []
    pairs = cKDTree(pts).query_pairs(radius_m, output_type="ndarray")
    n = pts.shape[0]
    graph = coo_matrix((np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    out = []
    for lab in np.unique(labels):
        idx = np.flatnonzero(labels == lab)
        centre = np.median(pts[idx], axis=0)
        spread = float(np.sqrt(np.mean(np.sum((pts[idx] - centre) ** 2, axis=1))))
        out.append(Cluster(centre, spread, int(np.unique(config_ids[idx]).size), idx))
    out.sort(key=lambda c: (-c.support, c.distance_m))
    return out
