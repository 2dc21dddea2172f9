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
    d = (b - a) / np.linalg.norm(b - a)
    n = np.array([-d[1], d[0]])
    return points - 2.0 * ((points - a) @ n)[..., None] * n


def _hit(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Intersection of segments p->q (rows) with segment a->b.

    Returns (ok, point): ok where the crossing lies strictly inside both segments.
    """
    r = q - p
    s = b - a
    with np.errstate(all="ignore"):
        denom = r[:, 0] * s[1] - r[:, 1] * s[0]
        ap = a - p
        t = (ap[:, 0] * s[1] - ap[:, 1] * s[0]) / denom
        u = (ap[:, 0] * r[:, 1] - ap[:, 1] * r[:, 0]) / denom
        ok = (np.abs(denom) > 1e-15) & (t > 1e-9) & (t < 1 - 1e-9) & (u >= -1e-12) & (u <= 1 + 1e-12)
        return ok, p + np.where(ok, t, 0.0)[:, None] * r


def _occluded(room: Room, p: np.ndarray, q: np.ndarray, skip: tuple[int, ...]) -> np.ndarray:
    """True where the open segment p->q crosses a wall other than those in ``skip``."""
    blocked = np.zeros(p.shape[0], dtype=bool)
    for w in range(room.n_walls):
        if w in skip:
            continue
        ok, _ = _hit(p, q, room.walls[w, 0], room.walls[w, 1])
        blocked |= ok
    return blocked


def _visible(room: Room, chain: list[np.ndarray], walls: tuple[int, ...], mics: np.ndarray) -> np.ndarray:
    """Trace each microphone's path back through the walls of an image to the source."""
    n = mics.shape[0]
    vis = np.ones(n, dtype=bool)
    point = mics.copy()
    prev_wall: tuple[int, ...] = ()
    for k in range(len(walls), 0, -1):
        w = walls[k - 1]
        target = np.broadcast_to(chain[k], point.shape)
        ok, hit = _hit(point, target, room.walls[w, 0], room.walls[w, 1])
        vis &= ok
        if not room.is_convex:
            vis &= ~_occluded(room, point, hit, skip=(w, *prev_wall))
        point = hit
        prev_wall = (w,)
    if not room.is_convex:
        src = np.broadcast_to(chain[0], point.shape)
        vis &= ~_occluded(room, point, src, skip=prev_wall)
    return vis


def image_sources(room: Room, source: np.ndarray, mics: np.ndarray, max_order: int) -> list[ImageSource]:
    """Every image up to ``max_order`` (the direct path is order 0), with visibility per microphone.

    A child image is only generated across a wall that its parent lies in front of;
    visibility is then decided per microphone by tracing the path back.
    """
    source = np.asarray(source, dtype=float)
    mics = np.atleast_2d(np.asarray(mics, dtype=float))
    normals = room.wall_normals()
    out: list[ImageSource] = []
    direct_vis = np.ones(mics.shape[0], dtype=bool)
    if not room.is_convex:
        direct_vis = ~_occluded(room, mics, np.broadcast_to(source, mics.shape), skip=())
    out.append(ImageSource(source.copy(), 0, (), direct_vis))
    frontier: list[tuple[list[np.ndarray], tuple[int, ...]]] = [([source], ())]
    for order in range(1, max_order + 1):
        nxt: list[tuple[list[np.ndarray], tuple[int, ...]]] = []
        for chain, walls in frontier:
            parent = chain[-1]
            for w in range(room.n_walls):
                if walls and walls[-1] == w:
                    continue
                a, b = room.walls[w]
                if float((parent - a) @ normals[w]) <= 1e-12:
                    continue  # parent behind this wall: no real reflection
                img = mirror(parent, a, b)
                new_chain = [*chain, img]
                new_walls = (*walls, w)
                nxt.append((new_chain, new_walls))
                out.append(ImageSource(img, order, new_walls, _visible(room, new_chain, new_walls, mics)))
        frontier = nxt
    return _merge_coincident(out)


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
