"""Room geometry: a validated floor polygon, extruded to a height for a 3D room, with its acoustics.

Without a height the room is the paper's flat world (2D images, no floor or
ceiling). With one it is a prism: the polygon is the floor, the ceiling is
``height`` above it. Surfaces absorb either uniformly, at the absorption that
gives ``rt60`` by Sabine's formula (2D or 3D), or per surface from
``materials``: each a pyroomacoustics material name (its octave-band energy
absorption averaged over the bands: a broadband model) or a coefficient.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from typing import Any

import numpy as np

from sim import furniture

SURFACES = ("walls", "floor", "ceiling")


class RoomError(ValueError):
    """A room description that cannot be simulated; the message names the field."""


def _segments_cross(p1: np.ndarray, p2: np.ndarray, q1: np.ndarray, q2: np.ndarray) -> bool:
    """Proper or touching intersection of two closed segments."""

    def orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
        return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    def on_seg(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> bool:
        return (
            min(a[0], b[0]) - 1e-12 <= c[0] <= max(a[0], b[0]) + 1e-12
            and min(a[1], b[1]) - 1e-12 <= c[1] <= max(a[1], b[1]) + 1e-12
        )

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and d1 * d2 != 0 and d3 * d4 != 0:
        return True
    eps = 1e-12
    return (
        (abs(d1) < eps and on_seg(q1, q2, p1))
        or (abs(d2) < eps and on_seg(q1, q2, p2))
        or (abs(d3) < eps and on_seg(p1, p2, q1))
        or (abs(d4) < eps and on_seg(p1, p2, q2))
    )


@dataclass(frozen=True)
class Room:
    """A 2D room: corners counter-clockwise in metres, room frame.

    Wall ``i`` runs from corner ``i`` to corner ``i + 1``; its inward normal
    points left of that direction, which is why the order must be
    counter-clockwise.
    """

    corners: np.ndarray
    rt60: float = 0.8
    c: float = 343.0
    height: float | None = None
    materials: dict[str, Any] | None = None
    furniture: Any = ()  # sim.furniture: the room file's list, parsed into Pieces
    walls: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        try:
            pts = np.asarray(self.corners, dtype=float)
        except (TypeError, ValueError) as exc:
            raise RoomError(f"corners: must be a list of [x, y] pairs in metres ({exc})") from exc
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise RoomError("corners: must be a list of [x, y] pairs in metres")
        if pts.shape[0] < 3:
            raise RoomError(f"corners: a room needs at least 3 corners, got {pts.shape[0]}")
        if not np.all(np.isfinite(pts)):
            raise RoomError("corners: every coordinate must be a finite number of metres")
        for name, value, lo, hi in (("rt60", self.rt60, 0.05, 10.0), ("c", self.c, 200.0, 450.0)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
                raise RoomError(f"{name}: must be a number in [{lo}, {hi}], got {value!r}")
        if self.height is not None and not (
            isinstance(self.height, (int, float)) and math.isfinite(self.height) and 1.0 <= self.height <= 20.0
        ):
            raise RoomError(f"height: must be a number in [1.0, 20.0] metres, got {self.height!r}")
        if self.materials is not None:
            object.__setattr__(self, "materials", _check_materials(self.materials, self.height))
        n = pts.shape[0]
        for i in range(n):
            if np.linalg.norm(pts[(i + 1) % n] - pts[i]) < 1e-6:
                raise RoomError(f"corners: corners {i} and {(i + 1) % n} coincide")
        for i in range(n):
            for j in range(i + 1, n):
                if j == i + 1 or (i == 0 and j == n - 1):
                    continue
                if _segments_cross(pts[i], pts[(i + 1) % n], pts[j], pts[(j + 1) % n]):
                    raise RoomError(f"corners: the polygon self-intersects (walls {i} and {j} cross)")
        area = 0.5 * float(np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1]))
        if abs(area) < 1e-6:
            raise RoomError("corners: the polygon has zero area")
        if area < 0:
            raise RoomError("corners: must be counter-clockwise (the signed area is negative)")
        object.__setattr__(self, "corners", pts)
        pts.setflags(write=False)
        walls = np.stack([pts, np.roll(pts, -1, axis=0)], axis=1)
        walls.setflags(write=False)
        object.__setattr__(self, "walls", walls)
        if not all(isinstance(p, furniture.Piece) for p in self.furniture):
            try:
                pieces = furniture.parse(self.furniture, self.contains, self.height, _absorption_of)
            except furniture.FurnitureError as exc:
                raise RoomError(str(exc)) from None
            object.__setattr__(self, "furniture", pieces)
        object.__setattr__(self, "furniture", tuple(self.furniture))

    @classmethod
    def rectangle(cls, width: float, depth: float, **kw: Any) -> Room:
        """An axis-aligned ``width`` x ``depth`` room with a corner at the origin."""
        return cls(np.array([[0.0, 0.0], [width, 0.0], [width, depth], [0.0, depth]]), **kw)

    @property
    def n_walls(self) -> int:
        return int(self.corners.shape[0])

    @property
    def is_3d(self) -> bool:
        return self.height is not None

    @cached_property
    def volume(self) -> float:
        assert self.height is not None
        return self.area * self.height

    def absorptions(self) -> dict[str, float]:
        """Energy absorption of the walls, the floor and the ceiling (floor and ceiling: 3D only).

        From ``materials`` when given; otherwise uniform, the Sabine absorption for ``rt60``
        (``pyroomacoustics.inverse_sabine``'s formula, in 2D or 3D).
        """
        if self.materials is not None:
            return {k: _absorption_of(v) for k, v in self.materials.items()}
        if self.height is None:
            alpha = 12.0 * math.log(10.0) * self.area / (self.c * self.perimeter * self.rt60)
        else:
            surface = self.perimeter * self.height + 2 * self.area
            alpha = 24.0 * math.log(10.0) * self.volume / (self.c * surface * self.rt60)
        if alpha > 1.0:
            raise RoomError(f"rt60: {self.rt60} s is too short for this room (absorption would exceed 1)")
        return dict.fromkeys(SURFACES if self.height is not None else ("walls",), alpha)

    def sabine_rt60(self) -> float:
        """The reverberation time Sabine's formula gives for the surfaces' absorptions."""
        a = self.absorptions()
        if self.height is None:
            return 12.0 * math.log(10.0) * self.area / (self.c * self.perimeter * a["walls"])
        absorbing = self.perimeter * self.height * a["walls"] + self.area * (a["floor"] + a["ceiling"])
        return 24.0 * math.log(10.0) * self.volume / (self.c * absorbing)

    @cached_property
    def area(self) -> float:
        p = self.corners
        return 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))

    @cached_property
    def perimeter(self) -> float:
        return float(np.sum(np.linalg.norm(self.walls[:, 1] - self.walls[:, 0], axis=1)))

    @cached_property
    def side_lengths(self) -> np.ndarray:
        return np.linalg.norm(self.walls[:, 1] - self.walls[:, 0], axis=1)

    @cached_property
    def shoebox_dims(self) -> tuple[float, float] | None:
        """(width, depth) when the room is an axis-aligned rectangle at the origin, else None.

        Only that case maps onto pyroomacoustics' fast ``ShoeBox``.
        """
        if self.n_walls != 4:
            return None
        lo, hi = self.corners.min(axis=0), self.corners.max(axis=0)
        if np.any(np.abs(lo) > 1e-9):
            return None
        box = {(0.0, 0.0), (hi[0], 0.0), (hi[0], hi[1]), (0.0, hi[1])}
        got = {(round(x, 9) + 0.0, round(y, 9) + 0.0) for x, y in self.corners}
        want = {(round(x, 9) + 0.0, round(y, 9) + 0.0) for x, y in box}
        return (float(hi[0]), float(hi[1])) if got == want else None

    @cached_property
    def is_convex(self) -> bool:
        p = self.corners
        e = np.roll(p, -1, axis=0) - p
        cross = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
        return bool(np.all(cross >= -1e-12))

    def wall_normals(self) -> np.ndarray:
        """Unit inward normals, one row per wall."""
        d = self.walls[:, 1] - self.walls[:, 0]
        n = np.stack([-d[:, 1], d[:, 0]], axis=1)
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """True where a point lies inside the room, at least ``margin`` metres from every wall."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        x, y = pts[:, 0:1], pts[:, 1:2]
        a, b = self.walls[:, 0], self.walls[:, 1]
        cond = (a[:, 1] > y) != (b[:, 1] > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xint = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
        inside = (np.sum(cond & (x < xint), axis=1) % 2) == 1
        if margin > 0:
            inside &= self.distance_to_walls(pts) >= margin
        return inside

    def clear_of_furniture(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """True where a point is at least ``margin`` metres from every piece's footprint."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        ok = np.ones(pts.shape[0], dtype=bool)
        for piece in self.furniture:
            ok &= piece.distance(pts) >= max(margin, 1e-9)
        return ok

    def distance_to_walls(self, points: np.ndarray) -> np.ndarray:
        """Distance from each point to the nearest wall segment."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))[:, None, :]
        a, b = self.walls[None, :, 0], self.walls[None, :, 1]
        ab = b - a
        t = np.clip(np.sum((pts - a) * ab, axis=2) / np.sum(ab * ab, axis=2), 0.0, 1.0)
        proj = a + t[..., None] * ab
        return np.min(np.linalg.norm(pts - proj, axis=2), axis=1)

    def to_dict(self) -> dict[str, object]:
        d: dict[str, object] = {"corners": self.corners.tolist(), "rt60": self.rt60, "c": self.c}
        if self.height is not None:
            d["height"] = self.height
        if self.materials is not None:
            d["materials"] = dict(self.materials)
        if self.furniture:
            d["furniture"] = [p.to_dict() for p in self.furniture]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> Room:
        """Build from the room-file JSON: ``{"corners": [[x, y], ...], "rt60"?, "height"?, "materials"?, "c"?}``."""
        if not isinstance(d, dict) or "corners" not in d:
            raise RoomError('corners: missing; a room file is {"corners": [[x, y], ...]}')
        unknown = set(d) - {"corners", "rt60", "c", "height", "materials", "furniture"}
        if unknown:
            raise RoomError(
                f"{sorted(unknown)[0]}: unknown field (allowed: corners, rt60, c, height, materials, furniture)"
            )
        if "materials" in d and "rt60" in d:
            raise RoomError("materials: give materials or rt60 (uniform absorption), not both")
        kw = {k: d[k] for k in ("rt60", "c", "height", "materials", "furniture") if k in d}
        return cls(d["corners"], **kw)  # type: ignore[arg-type]


@lru_cache(maxsize=256)
def _named_absorption(name: str) -> float:
    import pyroomacoustics as pra

    try:
        coeffs = pra.Material(name).energy_absorption["coeffs"]
    except (KeyError, TypeError, ValueError) as exc:
        raise RoomError(f"materials: no pyroomacoustics material named {name!r}") from exc
    return float(np.mean(coeffs))


def _absorption_of(v: Any) -> float:
    return _named_absorption(v) if isinstance(v, str) else float(v)


def _check_materials(m: Any, height: float | None) -> dict[str, Any]:
    if height is None:
        raise RoomError("materials: a room with materials needs a height (floor and ceiling are surfaces too)")
    if not isinstance(m, dict) or set(m) != set(SURFACES):
        raise RoomError(f"materials: must name exactly {', '.join(SURFACES)}, got {m!r}")
    for k in SURFACES:
        v = m[k]
        if isinstance(v, str):
            _named_absorption(v)
        elif not (isinstance(v, (int, float)) and not isinstance(v, bool) and 0.001 <= v <= 1.0):
            raise RoomError(
                f"materials.{k}: an energy absorption coefficient in [0.001, 1] or a material name, got {v!r}"
            )
    return {k: m[k] for k in SURFACES}
