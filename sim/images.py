"""Image sources of a polygonal room, with per-microphone visibility.

This is the simulator's ground truth (Allen and Berkley's image method, with
Borish's validity test for arbitrary polygons): tests and benchmarks compare
estimates with it, and the fast renderer draws its early reflections from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from sim.room import Room


@dataclass(frozen=True)
class ImageSource:
    """One image: its position, order, the walls it reflects on (first to last) and visibility."""

    position: np.ndarray
    order: int
    walls: tuple[int, ...]
    visible: np.ndarray  # bool per microphone: is the reflection path valid and unoccluded

    def to_dict(self) -> dict[str, object]:
        return {
            "position": self.position.tolist(),
            "order": self.order,
            "walls": list(self.walls),
            "visible": self.visible.tolist(),
        }


def mirror(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Mirror points across the line through a and b."""
    n = _mirror_normal(a, b)
    return points - 2.0 * ((points - a) @ n)[..., None] * n


def _crossing(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where segments p->q cross segments a->b, broadcast over their leading axes: (ok, t), ok where the
    crossing lies strictly inside both, t its place along p->q."""
    r = q - p
    s = b - a
    with np.errstate(all="ignore"):
        denom = r[..., 0] * s[..., 1] - r[..., 1] * s[..., 0]
        ap = a - p
        t = (ap[..., 0] * s[..., 1] - ap[..., 1] * s[..., 0]) / denom
        u = (ap[..., 0] * r[..., 1] - ap[..., 1] * r[..., 0]) / denom
        ok = (np.abs(denom) > 1e-15) & (t > 1e-9) & (t < 1 - 1e-9) & (u >= -1e-12) & (u <= 1 + 1e-12)
    return ok, t


def _occluded(room: Room, p: np.ndarray, q: np.ndarray, skip: np.ndarray) -> np.ndarray:
    """True where the open segment p->q crosses a wall not masked by ``skip``, every wall at once (a
    non-convex room's renders spend most of their time here). ``p``, ``q``: [..., 2]; ``skip``: [..., walls]
    bool, broadcast against ``p``'s leading axes."""
    ok, _ = _crossing(p[..., None, :], q[..., None, :], room.walls[:, 0], room.walls[:, 1])
    return np.asarray((ok & ~skip).any(axis=-1))


def _visible(room: Room, chains: np.ndarray, walls: np.ndarray, mics: np.ndarray) -> np.ndarray:
    """Trace each microphone's path back through the walls of each image to the source: ``chains``
    [images, order + 1, 2] (the source, then each image in turn), ``walls`` [images, order]; returns
    [images, microphones]. One order's images at once: a render in a many-walled room makes hundreds."""
    n, k = walls.shape
    convex = room.is_convex
    vis = np.ones((n, mics.shape[0]), dtype=bool)
    point = np.broadcast_to(mics, (n, *mics.shape))
    rows = np.arange(n)
    skip = np.zeros((n, room.n_walls), dtype=bool)
    for j in range(k, 0, -1):
        w = walls[:, j - 1]
        target = np.broadcast_to(chains[:, j][:, None, :], point.shape)
        ok, t = _crossing(point, target, room.walls[w, 0][:, None, :], room.walls[w, 1][:, None, :])
        hit = point + np.where(ok, t, 0.0)[..., None] * (target - point)
        vis &= ok
        if not convex:
            skip[rows, w] = True  # this wall, and the one the path left before it
            vis &= ~_occluded(room, point, hit, skip[:, None, :])
            skip[:] = False
            skip[rows, w] = True
        point = hit
    if not convex:
        src = np.broadcast_to(chains[:, 0][:, None, :], point.shape)
        vis &= ~_occluded(room, point, src, skip[:, None, :])
    return vis


def image_sources(room: Room, source: np.ndarray, mics: np.ndarray, max_order: int) -> list[ImageSource]:
    """Every image up to ``max_order`` (the direct path is order 0), with visibility per microphone.

    A child image is only generated across a wall that its parent lies in front of;
    visibility is then decided per microphone by tracing the path back.
    """
    source = np.asarray(source, dtype=float)
    mics = np.atleast_2d(np.asarray(mics, dtype=float))
    normals = room.wall_normals()
    mirrors = np.array([_mirror_normal(a, b) for a, b in room.walls])
    out: list[ImageSource] = []
    direct_vis = np.ones(mics.shape[0], dtype=bool)
    if not room.is_convex:
        direct_vis = ~_occluded(room, mics, np.broadcast_to(source, mics.shape), np.zeros(room.n_walls, dtype=bool))
    out.append(ImageSource(source.copy(), 0, (), direct_vis))
    chains = source[None, None, :]
    walls = np.zeros((1, 0), dtype=int)
    a = room.walls[:, 0]
    for order in range(1, max_order + 1):
        parent = chains[:, -1]
        rel = parent[:, None, :] - a[None]
        front = rel[..., 0] * normals[:, 0] + rel[..., 1] * normals[:, 1] > 1e-12  # behind a wall: no reflection
        if order > 1:
            front[np.arange(len(walls)), walls[:, -1]] = False
        i, w = np.nonzero(front)
        off = rel[i, w]
        img = parent[i] - 2.0 * (off[:, 0] * mirrors[w, 0] + off[:, 1] * mirrors[w, 1])[:, None] * mirrors[w]
        chains = np.concatenate([chains[i], img[:, None, :]], axis=1)
        walls = np.concatenate([walls[i], w[:, None]], axis=1)
        vis = _visible(room, chains, walls, mics)
        out.extend(ImageSource(img[r].copy(), order, tuple(walls[r].tolist()), vis[r]) for r in range(len(w)))
    return _merge_coincident(out)


def _mirror_normal(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The unit normal ``mirror`` reflects across, for the line through a and b."""
    d = (b - a) / np.linalg.norm(b - a)
    return np.array([-d[1], d[0]])


def _merge_coincident(images: list[ImageSource]) -> list[ImageSource]:
    """Merge images that coincide (a rectangle's I_ij and I_ji): one position, visibility OR-ed.

    Each sequence is valid for part of the room only; together they are one
    physical arrival, and the renderer must count it once.
    """
    merged: dict[tuple[int, int], int] = {}
    out: list[ImageSource] = []
    for im in images:
        key = (round(float(im.position[0]) * 1e7), round(float(im.position[1]) * 1e7))
        if key in merged:
            k = merged[key]
            old = out[k]
            if old.order == im.order:
                out[k] = ImageSource(old.position, old.order, old.walls, old.visible | im.visible)
                continue
        merged[key] = len(out)
        out.append(im)
    return out


@lru_cache(maxsize=64)
def lattice(width: float, depth: float, max_order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Image lattice of an axis-aligned rectangle with a corner at the origin.

    Returns (sign, offset, order): image = sign * source + offset. Every image of
    a rectangle is valid from everywhere inside it, so no visibility test is needed.
    """
    k = np.arange(-(max_order // 2) - 1, max_order // 2 + 2)
    sign1 = np.concatenate([np.ones(k.size), -np.ones(k.size)])
    refl_x = np.concatenate([np.abs(2 * k), np.abs(2 * k - 1)])
    order = refl_x[:, None] + refl_x[None, :]
    keep = order <= max_order
    sign = np.stack(np.broadcast_arrays(sign1[:, None], sign1[None, :]), axis=-1)[keep]
    shift = np.concatenate([2 * k, 2 * k]).astype(float)
    offset = np.stack(np.broadcast_arrays(shift[:, None] * width, shift[None, :] * depth), axis=-1)[keep]
    return sign, offset, order[keep]


@dataclass(frozen=True)
class ImageSource3D:
    """An image of a prism room: plan image ``walls`` combined with ``floor`` and ``ceiling`` reflections.

    ``position`` is (x, y, z) with z relative to the acoustic plane (the loudspeaker's
    height); the plan path decides visibility, since vertical walls project a 3D path
    onto the plan's. ``surfaces`` names every reflection (walls by index).
    """

    position: np.ndarray
    order: int
    walls: tuple[int, ...]
    floor: int
    ceiling: int
    visible: np.ndarray

    @property
    def surfaces(self) -> tuple[str, ...]:
        return (*(f"wall {w}" for w in self.walls), *("floor",) * self.floor, *("ceiling",) * self.ceiling)

    @property
    def kind(self) -> str:
        """``direct``, ``wall`` (in plane), ``floor``, ``ceiling``, ``vertical`` (floor and ceiling only) or
        ``mixed`` (walls seen through the floor or the ceiling)."""
        if not self.walls:
            if self.floor == self.ceiling == 0:
                return "direct"
            if self.ceiling == 0 and self.floor == 1:
                return "floor"
            if self.floor == 0 and self.ceiling == 1:
                return "ceiling"
            return "vertical"
        return "wall" if self.floor == self.ceiling == 0 else "mixed"

    def to_dict(self) -> dict[str, object]:
        return {
            "position": self.position.tolist(),
            "order": self.order,
            "surfaces": list(self.surfaces),
            "kind": self.kind,
            "visible": self.visible.tolist(),
        }


def vertical_images(height: float, z_src: float, max_order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The floor-ceiling mirror series of a source ``z_src`` above the floor of a room ``height`` high.

    Returns (dz, floors, ceilings): each image's height above the source and how often it
    reflects on the floor and on the ceiling, up to ``max_order`` reflections in all.
    Images ``2kH + h`` reflect ``|k|`` times on each; images ``2kH - h`` reflect ``|k|`` times
    on the ceiling and ``|k - 1|`` times on the floor.
    """
    dz, fl, ce = [], [], []
    for k in range(-(max_order // 2) - 1, max_order // 2 + 2):
        dz.append(2 * k * height)  # z = 2kH + h
        fl.append(abs(k))
        ce.append(abs(k))
        dz.append(2 * k * height - 2 * z_src)  # z = 2kH - h
        fl.append(k - 1 if k >= 1 else -k + 1)
        ce.append(k if k >= 1 else -k)
    d, f, c = np.array(dz), np.array(fl), np.array(ce)
    keep = f + c <= max_order
    return d[keep], f[keep], c[keep]


def image_sources_3d(
    room: Room, source: np.ndarray, mics: np.ndarray, z_src: float, max_order: int
) -> list[ImageSource3D]:
    """Every image of the prism up to ``max_order`` reflections in all, plan images times the vertical series."""
    assert room.height is not None
    plan = image_sources(room, source, mics, max_order)
    dz, fl, ce = vertical_images(room.height, z_src, max_order)
    out = []
    for im in plan:
        for z, f, c in zip(dz, fl, ce, strict=True):
            if im.order + f + c > max_order:
                continue
            out.append(
                ImageSource3D(np.array([*im.position, z]), im.order + int(f + c), im.walls, int(f), int(c), im.visible)
            )
    return out
