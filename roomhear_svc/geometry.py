"""Plane geometry the planner, the estimation and the contracts share: rotations and polygon areas.

The simulator keeps its own (``sim`` imports nothing of ours): the truth is computed by code the
estimate does not share.
"""

from __future__ import annotations

import math

import numpy as np


def rotation(angle_rad: float) -> np.ndarray:
    """The 2-D rotation by ``angle_rad``: a robot-frame vector into the frame the robot's heading is in."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


def rotate(x: float, y: float, angle_rad: float) -> tuple[float, float]:
    """(x, y) turned by ``angle_rad``: from a frame at that heading into the one it is measured in."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return c * x - s * y, s * x + c * y


def unrotate(x: float, y: float, angle_rad: float) -> tuple[float, float]:
    """The inverse of ``rotate``: (x, y) into the frame of a robot heading ``angle_rad``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return c * x + s * y, -s * x + c * y


def polygon_area(corners: np.ndarray) -> float:
    """Signed area (shoelace): positive for counter-clockwise corners."""
    p = np.asarray(corners, dtype=float)
    return 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))
