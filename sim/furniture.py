"""Furniture: finite reflectors inside a prism room (boxes and thin horizontal plates).

A room file's ``furniture`` is a list of pieces, each one of

- ``{"kind": "box", "center": [x, y], "size": [w, d, h], "yaw_deg"?: 0, "z_m"?: 0, "material"?: ...}``:
  a shelf, a wardrobe, a sofa, a screen (a thin box): four vertical faces and a top (a bottom too when
  raised off the floor by ``z_m``);
- ``{"kind": "plate", "center": [x, y], "size": [w, d], "z_m": 0.75, "yaw_deg"?: 0, "material"?: ...}``:
  a table top, a shelf board: one horizontal rectangle, heard from both sides.

``material`` is a pyroomacoustics material name or an energy absorption coefficient (default
``wood_16mm``). A face reflects the way a wall does, but only where its reflection point falls on
it: the image of the source in the face's plane exists for a microphone only if the line from the
image to the microphone crosses the plane inside the face (the image method's visibility test for
a finite reflector). Only first-order reflections off furniture are rendered; a piece shadows the
direct sound and the walls' first-order reflections whose paths pass through it, and leaves higher
orders alone (docs/acoustics.md says what that leaves out). pyroomacoustics has no finite
reflectors, so a furnished room renders with the fast engine only.

Furniture is an obstacle too: the robot's footprint and arms keep clear of every piece's footprint,
whatever its height (a rig's bumper does not know what is low enough to reach over).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

DEFAULT_MATERIAL = "wood_16mm"
KINDS = ("box", "plate")


class FurnitureError(ValueError):
    """A piece the simulator cannot build; the message names the field (``furniture[i].size``)."""


@dataclass(frozen=True)
class Face:
    """One reflecting rectangle: centre, unit normal, two in-plane unit axes, their half lengths."""

    piece: int
    name: str
    centre: np.ndarray
    normal: np.ndarray
    u: np.ndarray
    v: np.ndarray
    half: tuple[float, float]
    beta: float  # pressure reflection coefficient, sqrt(1 - absorption)
    two_sided: bool  # a thin plate reflects from above and from below

    def on_face(self, q: np.ndarray) -> np.ndarray:
        """Whether points ``q`` (..., 3) in the face's plane lie on it."""
        d = q - self.centre
        return (np.abs(d @ self.u) <= self.half[0]) & (np.abs(d @ self.v) <= self.half[1])


@dataclass(frozen=True)
class Piece:
    kind: str
    center: tuple[float, float]
    size: tuple[float, ...]
    yaw_deg: float
    z_m: float
    material: Any
    absorption: float

    @property
    def top_m(self) -> float:
        return self.z_m + (self.size[2] if self.kind == "box" else 0.0)

    def footprint(self) -> np.ndarray:
        """The piece's outline on the floor, counter-clockwise (4 x 2)."""
        w, d = self.size[0] / 2, self.size[1] / 2
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        local = np.array([[-w, -d], [w, -d], [w, d], [-w, d]])
        return local @ np.array([[c, s], [-s, c]]) + np.asarray(self.center)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Each point's distance to the footprint (0 inside it)."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        local = (pts - np.asarray(self.center)) @ np.array([[c, -s], [s, c]])
        out = np.maximum(np.abs(local) - np.array([self.size[0] / 2, self.size[1] / 2]), 0.0)
        return np.linalg.norm(out, axis=1)

    def faces(self, index: int) -> list[Face]:
        """The piece's reflecting rectangles, room frame, z above the floor."""
        beta = math.sqrt(1.0 - self.absorption)
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        ex, ey, ez = np.array([c, s, 0.0]), np.array([-s, c, 0.0]), np.array([0.0, 0.0, 1.0])
        cx, cy = self.center
        if self.kind == "plate":
            mid = np.array([cx, cy, self.z_m])
            return [Face(index, "plate", mid, ez, ex, ey, (self.size[0] / 2, self.size[1] / 2), beta, True)]
        w, d, h = self.size
        mid = np.array([cx, cy, self.z_m + h / 2])
        out = [
            Face(index, "front", mid - ey * d / 2, -ey, ex, ez, (w / 2, h / 2), beta, False),
            Face(index, "back", mid + ey * d / 2, ey, ex, ez, (w / 2, h / 2), beta, False),
            Face(index, "left", mid - ex * w / 2, -ex, ey, ez, (d / 2, h / 2), beta, False),
            Face(index, "right", mid + ex * w / 2, ex, ey, ez, (d / 2, h / 2), beta, False),
            Face(index, "top", mid + ez * h / 2, ez, ex, ey, (w / 2, d / 2), beta, False),
        ]
        if self.z_m > 0:
            out.append(Face(index, "bottom", mid - ez * h / 2, -ez, ex, ey, (w / 2, d / 2), beta, False))
        return out

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"kind": self.kind, "center": list(self.center), "size": list(self.size)}
        d.update(yaw_deg=self.yaw_deg, z_m=self.z_m, material=self.material)
        return d


def _number(v: Any, field: str, lo: float, hi: float) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
        raise FurnitureError(f"{field}: a number in [{lo:g}, {hi:g}], got {v!r}")
    return float(v)


def parse(items: Any, inside: Any, height: float | None, absorption_of: Any) -> tuple[Piece, ...]:
    """The room file's ``furniture``, checked against the room (``inside(points)``: the room's outline
    test); errors name the piece and its field."""
    if not isinstance(items, (list, tuple)):
        raise FurnitureError("furniture: a list of pieces, each a box or a plate")
    if items and height is None:
        raise FurnitureError("furniture: needs a room with a height (a piece stands on the floor)")
    out = []
    for i, it in enumerate(items):
        f = f"furniture[{i}]"
        if not isinstance(it, dict):
            raise FurnitureError(f"{f}: an object with kind, center, size")
        kind = it.get("kind")
        if kind not in KINDS:
            raise FurnitureError(f"{f}.kind: one of {', '.join(KINDS)}, got {kind!r}")
        allowed = {"kind", "center", "size", "yaw_deg", "z_m", "material"}
        unknown = sorted(set(it) - allowed)
        if unknown:
            raise FurnitureError(f"{f}.{unknown[0]}: unknown field (allowed: {', '.join(sorted(allowed))})")
        centre = it.get("center")
        if not (isinstance(centre, list) and len(centre) == 2):
            raise FurnitureError(f"{f}.center: [x, y] in metres, got {centre!r}")
        cxy = tuple(_number(v, f"{f}.center", -1e3, 1e3) for v in centre)
        size = it.get("size")
        n = 3 if kind == "box" else 2
        if not (isinstance(size, list) and len(size) == n):
            raise FurnitureError(f"{f}.size: {'[w, d, h]' if n == 3 else '[w, d]'} in metres, got {size!r}")
        sz = tuple(_number(v, f"{f}.size", 0.01, 20.0) for v in size)
        yaw = _number(it.get("yaw_deg", 0.0), f"{f}.yaw_deg", -360.0, 360.0)
        assert height is not None
        z = _number(it.get("z_m", 0.75 if kind == "plate" else 0.0), f"{f}.z_m", 0.0, height)
        top = z + (sz[2] if kind == "box" else 0.0)
        if top > height:
            raise FurnitureError(f"{f}.size: its top ({top:g} m) must lie under the ceiling ({height:g} m)")
        material = it.get("material", DEFAULT_MATERIAL)
        try:
            absorption = float(absorption_of(material))
        except (ValueError, TypeError) as exc:
            raise FurnitureError(f"{f}.material: {exc}") from None
        if not 0.001 <= absorption <= 1.0:
            raise FurnitureError(f"{f}.material: an absorption in [0.001, 1] or a material name, got {material!r}")
        piece = Piece(str(kind), cxy, sz, yaw, z, material, absorption)  # type: ignore[arg-type]
        if not np.all(inside(piece.footprint())):
            raise FurnitureError(f"{f}: its footprint must lie inside the room")
        out.append(piece)
    return tuple(out)


def faces(pieces: tuple[Piece, ...]) -> list[Face]:
    return [face for i, p in enumerate(pieces) for face in p.faces(i)]


def images(
    pieces: tuple[Piece, ...], source: np.ndarray, mics: np.ndarray
) -> tuple[np.ndarray, np.ndarray, list[Face]]:
    """First-order images of ``source`` (x, y, z above the floor) in every face, and their gains per
    microphone (mics x images): ``beta`` where the reflection point lies on the face and neither
    the source nor the microphone is behind it, else 0."""
    fs = faces(pieces)
    if not fs:
        return np.zeros((0, 3)), np.zeros((mics.shape[0], 0)), []
    pos, gain = [], []
    for face in fs:
        ds = float((source - face.centre) @ face.normal)
        n = face.normal if ds > 0 or not face.two_sided else -face.normal
        ds = abs(ds) if face.two_sided else ds
        img = source - 2 * ds * n
        dm = (mics - face.centre) @ n
        front = (ds > 0) & (dm > 0)
        t = ds / np.maximum(ds + dm, 1e-12)  # where the line from the image to each mic meets the plane
        q = img + t[:, None] * (mics - img)
        pos.append(img)
        gain.append(np.where(front & face.on_face(q), face.beta, 0.0))
    return np.array(pos), np.array(gain).T, fs


def blocked(pieces: tuple[Piece, ...], p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Whether each segment ``p[k] -> q[k]`` (k x 3) passes through a piece (a box's volume, a plate's
    rectangle); segments that only touch a face where they end are not blocked."""
    p, q = np.atleast_2d(p), np.atleast_2d(q)
    out = np.zeros(p.shape[0], dtype=bool)
    eps = 1e-6
    for piece in pieces:
        c, s = math.cos(math.radians(piece.yaw_deg)), math.sin(math.radians(piece.yaw_deg))
        rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # room -> piece axes
        mid = np.array([*piece.center, 0.0])
        a, b = (p - mid) @ rot.T, (q - mid) @ rot.T
        if piece.kind == "box":
            lo = np.array([-piece.size[0] / 2, -piece.size[1] / 2, piece.z_m])
            hi = np.array([piece.size[0] / 2, piece.size[1] / 2, piece.top_m])
        else:
            lo = np.array([-piece.size[0] / 2, -piece.size[1] / 2, piece.z_m])
            hi = np.array([piece.size[0] / 2, piece.size[1] / 2, piece.z_m])
        d = b - a
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - a) / d, (hi - a) / d
        tmin = np.where(d == 0, np.where((a >= lo) & (a <= hi), -np.inf, np.inf), np.minimum(t1, t2))
        tmax = np.where(d == 0, np.where((a >= lo) & (a <= hi), np.inf, -np.inf), np.maximum(t1, t2))
        enter, leave = tmin.max(axis=1), tmax.min(axis=1)
        out |= (enter <= leave) & (leave > eps) & (enter < 1 - eps)
    return out


def shadowed(
    pieces: tuple[Piece, ...], imgs: np.ndarray, orders: np.ndarray, source: np.ndarray, mics: np.ndarray
) -> np.ndarray:
    """Which of the direct sound and the first-order reflections (``orders`` 0 and 1 of the images
    ``imgs``, all x, y, z above the floor) a piece blocks, per microphone (mics x images).

    A first-order image's path bends where the line from it to the microphone crosses the plane that
    bisects the image and the source (its mirror); both legs are tested. Higher orders: never.
    """
    out = np.zeros((mics.shape[0], imgs.shape[0]), dtype=bool)
    if not pieces:
        return out
    for j in np.flatnonzero(orders <= 1):
        img = imgs[j]
        if orders[j] == 0:
            out[:, j] = blocked(pieces, np.broadcast_to(source, mics.shape), mics)
            continue
        n = source - img
        n = n / max(float(np.linalg.norm(n)), 1e-12)
        mid = (source + img) / 2
        t = ((mid - img) @ n) / np.maximum((mics - img) @ n, 1e-12)
        q = img + t[:, None] * (mics - img)
        out[:, j] = blocked(pieces, np.broadcast_to(source, q.shape), q) | blocked(pieces, q, mics)
    return out


def reflections(pieces: tuple[Piece, ...], source: np.ndarray, mics: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``images`` with each reflection's two legs tested against the other pieces (one piece shadows
    another's reflection): positions (n x 3) and gains (mics x n)."""
    pos, gain, fs = images(pieces, source, mics)
    for j, face in enumerate(fs):
        others = tuple(p for i, p in enumerate(pieces) if i != face.piece)
        heard = gain[:, j] > 0
        if not others or not heard.any():
            continue
        n = face.normal
        ds = abs(float((source - face.centre) @ n))
        dm = np.abs((mics - face.centre) @ n)
        q = pos[j] + (ds / np.maximum(ds + dm, 1e-12))[:, None] * (mics - pos[j])
        cut = blocked(others, np.broadcast_to(source, q.shape), q) | blocked(others, q, mics)
        gain[:, j] = np.where(cut, 0.0, gain[:, j])
    return pos, gain
