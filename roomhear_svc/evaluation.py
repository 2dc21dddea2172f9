"""Errors of a map against a known room (the simulator's truth), as paper.md defines them.

- dimension error (rectangles, and per side in general): |estimated side - true side| of matched walls;
- wall error: distance from the true wall's midpoint to the estimated line;
- corner error: distance between matched corners.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment

from roomhear_svc.estimation.walls import Wall, angle_diff, canonical
from roomhear_svc.geometry import polygon_area


def true_walls(corners: np.ndarray) -> list[Wall]:
    """Walls of a counter-clockwise polygon, in its own frame (which must contain the origin)."""
    out = []
    n = corners.shape[0]
    for i in range(n):
        a, b = corners[i], corners[(i + 1) % n]
        d = b - a
        normal = np.array([d[1], -d[0]]) / np.linalg.norm(d)  # right of a CCW edge: outward
        out.append(canonical(normal, float(normal @ a)))
    return out


def errors(est_corners: np.ndarray | None, truth_corners: np.ndarray) -> dict[str, object]:
    """Match the estimated polygon's walls and corners to the truth and report the errors (metres).

    Both polygons are counter-clockwise in the robot's start frame; each edge's line is a wall.
    """
    truth_corners = np.asarray(truth_corners, dtype=float)
    tw = true_walls(truth_corners)
    n_true = len(tw)
    if est_corners is None or len(est_corners) < 3:
        return {"walls_found": 0, "walls_true": n_true, "shape_correct": False}
    est = np.asarray(est_corners, dtype=float)
    ew = true_walls(est)
    sides = np.linalg.norm(np.roll(est, -1, axis=0) - est, axis=1)
    # edges on one line (a T's shoulders, a floor plan's notch) are told apart by where they lie
    est_mid = (est + np.roll(est, -1, axis=0)) / 2
    true_mid = (truth_corners + np.roll(truth_corners, -1, axis=0)) / 2
    cost = np.array(
        [
            [
                angle_diff(a.angle_rad, b.angle_rad) * 10.0
                + abs(a.offset_m - b.offset_m)
                + 1e-3 * float(np.linalg.norm(est_mid[i] - true_mid[j]))
                for j, b in enumerate(tw)
            ]
            for i, a in enumerate(ew)
        ]
    )
    rows, cols = linear_sum_assignment(cost)
    true_sides = np.linalg.norm(np.roll(truth_corners, -1, axis=0) - truth_corners, axis=1)
    side_err, wall_err, matched = [], [], []
    for r, c in zip(rows, cols, strict=True):
        if (
            angle_diff(ew[r].angle_rad, tw[c].angle_rad) > math.radians(10)
            or abs(ew[r].offset_m - tw[c].offset_m) > 0.5
        ):
            continue
        matched.append((int(r), int(c)))
        side_err.append(abs(float(sides[r]) - float(true_sides[c])))
        mid = (truth_corners[c] + truth_corners[(c + 1) % n_true]) / 2
        wall_err.append(abs(float(ew[r].signed_distance(mid)[0])))
    d = np.linalg.norm(est[:, None, :] - truth_corners[None, :, :], axis=2)
    cr, cc = linear_sum_assignment(d)
    corner_err = [float(d[i, j]) for i, j in zip(cr, cc, strict=True)]
    shape_ok = len(ew) == n_true and len(matched) == n_true
    return {
        "walls_found": len(ew),
        "walls_true": n_true,
        "shape_correct": shape_ok,
        "side_error_m": side_err,
        "wall_error_m": wall_err,
        "corner_error_m": corner_err,
        "max_side_error_m": max(side_err) if side_err else None,
        "max_corner_error_m": max(corner_err) if corner_err else None,
        "area_error_m2": abs(polygon_area(est) - polygon_area(truth_corners)),
    }
