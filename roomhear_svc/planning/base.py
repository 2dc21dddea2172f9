"""What a planner asks for and what it is told; the map it keeps.

Frames: the planner works in the robot's start frame (odometry). A ``Move`` is
a displacement in that frame; the mission turns it into a base command.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from roomhear_svc.config import MissionConfig
from roomhear_svc.estimation.clusters import Cluster
from roomhear_svc.estimation.stop import StopAnalysis, StopParams
from roomhear_svc.estimation.walls import Polygon, Wall, approx_equal, reflective_point_ok, transform
from roomhear_svc.geometry import rotation


@dataclass(frozen=True)
class Scan:
    """Measure at the current place: every arm orientation at one extension."""

    extension_m: float
    rotations_rad: tuple[float, ...]


@dataclass(frozen=True)
class Move:
    """Drive by (dx, dy) metres in the start frame, keeping the heading, or (``face``) ending facing the
    way it drove: a base turns to face its way, so the next step the same way then needs no turn."""

    dx_m: float
    dy_m: float
    face: bool = False
    arms_m: float | None = None  # the arms drawn in to this extension first: a place nearer a wall than they reach


@dataclass(frozen=True)
class Finish:
    success: bool
    reason: str


Action = Scan | Move | Finish


@dataclass(frozen=True)
class ScanResult:
    pose: np.ndarray  # odometry (x, y, heading) in the start frame
    extension_m: float
    analysis: StopAnalysis
    averaged: bool = False  # some configuration needed its sweeps averaged: the stop was noisy


@dataclass(frozen=True)
class MoveResult:
    pose: np.ndarray
    travelled_m: float
    contact: bool


Observation = ScanResult | MoveResult


@dataclass
class ConfirmedWall:
    wall: Wall  # start frame
    views: list[tuple[int, Wall]]  # (stop number, the estimate from that stop)


@dataclass(frozen=True)
class Heard:
    """A candidate first-order image heard at a stop, kept in the start frame for later checks."""

    stop: int
    image: np.ndarray
    source: np.ndarray
    mics: np.ndarray
    wall: Wall
    support: int = 0


@dataclass
class MapState:
    """What the robot knows: confirmed walls, the room once closed, where it has been."""

    confirmed: list[ConfirmedWall] = field(default_factory=list)
    examined: list[Heard] = field(default_factory=list)  # every candidate reported so far
    polygon: Polygon | None = None
    stops: list[np.ndarray] = field(default_factory=list)  # pose of each stop
    clusters: list[tuple[int, np.ndarray, int]] = field(default_factory=list)  # (stop, image in start frame, support)
    strays: list[Wall] = field(default_factory=list)  # candidates listened for again and not heard: not walls
    verification_stops: int = 0  # of the stops, those made after the walls closed, for the closure's evidence
    # The evidence a closure is judged on, kept where the mission can read it whichever planner ran:
    echoes: list[Heard] = field(default_factory=list)  # every first-order echo heard (start frame)
    places: list[np.ndarray] = field(default_factory=list)  # where each stop listened (start frame)
    images: list[np.ndarray] = field(default_factory=list)  # every cluster each stop heard (start frame)
    # surfaces heard inside the room (``planning.reflectors``), each with a ``wall`` (a planner's track)
    reflectors: list[Any] = field(default_factory=list)

    def walls(self) -> list[Wall]:
        return [c.wall for c in self.confirmed]

    def open_candidates(self, angle_tol_rad: float, offset_tol_m: float, margin_m: float = 0.05) -> list[Heard]:
        """Heard walls that cut the closed polygon: evidence that the room is not finished yet.

        Theorem 1 alone closes a pentagon as soon as three alternate walls meet
        in a triangle; a wall heard inside that triangle (a first-order image that
        still passes the reflective-point test against every confirmed wall)
        shows the triangle is too big.
        """
        if self.polygon is None:
            return []
        known = self.walls()
        out = []
        for h in self.examined:
            inside = [r.wall for r in self.reflectors]  # a reflector's echoes come from inside: they are its
            if any(approx_equal(h.wall, w, angle_tol_rad, offset_tol_m) for w in known + self.strays + inside):
                continue
            if not reflective_point_ok(h.image, h.mics, h.source, known):
                continue
            side = h.wall.signed_distance(self.polygon.corners)
            if np.max(side) > margin_m and np.min(side) < -margin_m:
                out.append(h)
        return out


class Planner(Protocol):
    map: MapState

    def start(self) -> Action: ...
    def observe(self, obs: Observation) -> Action: ...


def stop_images(pose: np.ndarray, analysis: StopAnalysis, prm: StopParams | None = None) -> np.ndarray:
    """Every image a stop's clusters put in the start frame (rows), where a corner's own echo is looked for;
    with ``prm``, only its strong ones (``StopAnalysis.strong``: heard as loudly as a wall's first order)."""
    cls = analysis.clusters if prm is None else analysis.strong(prm)
    clusters = np.asarray([cl.position for cl in cls], dtype=float).reshape(-1, 2)
    return pose[:2] + clusters @ rotation(pose[2]).T


def hear(stop_no: int, pose: np.ndarray, analysis: StopAnalysis, fo: list[tuple[Cluster, Wall]]) -> list[Heard]:
    """A stop's first-order candidates (robot frame) carried into the start frame by the stop's pose."""
    rot = rotation(pose[2])
    return [
        Heard(
            stop_no,
            pose[:2] + rot @ cl.position,
            pose[:2].copy(),
            pose[:2] + analysis.mics_of(cl) @ rot.T,
            transform(w, pose),
            cl.support,
        )
        for cl, w in fo
    ]


def clearance(cfg: MissionConfig, arms_m: float | None = None) -> float:
    """How far the robot's centre keeps from any wall: footprint or arms (at ``arms_m``, else fully out),
    whichever reaches farther, + 5 cm."""
    return max(cfg.robot_radius_m, (max(cfg.extensions_m) if arms_m is None else arms_m) + 0.02) + 0.05


def reach(
    pose: np.ndarray, d: np.ndarray, walls: list[Wall], cfg: MissionConfig, clearance_m: float | None = None
) -> float:
    """How far (up to one step) the robot may go along unit ``d`` and keep its clearance from ``walls``."""
    p = pose[:2]
    s = cfg.step_m
    c = clearance(cfg) if clearance_m is None else clearance_m
    for w in walls:
        nd = float(w.normal @ d)
        if nd > 1e-9:
            s = min(s, (w.offset_m - c - float(w.normal @ p)) / nd)
    return max(s, 0.0)
