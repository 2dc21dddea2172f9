"""The simulated world: one room, one robot (true pose and arm state), one truth.

Every driver's sim backend acts on this object (in-process) or on the world
service that wraps it (multi-process), so base, arms and audio agree on where
the robot really is. Randomness is drawn from streams keyed by the seed and a
purpose and counter, so a mission is the same whatever order services run in.
"""

from __future__ import annotations

import hashlib
import json
import math
import uuid
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from sim import transducers
from sim.acoustics import Engine, check_render, direct_peak, render_rirs
from sim.images import ImageSource, ImageSource3D, image_sources, image_sources_3d
from sim.room import Room, RoomError
from sim.transducers import pair_responses

N_MICS = 4
EXT_MIN_M, EXT_MAX_M = 0.1, 0.5


def mic_offsets(rotation_rad: float, extensions_m: np.ndarray) -> np.ndarray:
    """Microphone positions in the robot frame: arm k at rotation + k * 90 degrees."""
    ang = rotation_rad + np.arange(N_MICS) * (np.pi / 2)
    ext = np.asarray(extensions_m, dtype=float)
    return np.stack([ext * np.cos(ang), ext * np.sin(ang)], axis=1)


def to_world(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Robot-frame points to the room frame for pose (x, y, heading)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    rot = np.array([[c, -s], [s, c]])
    return np.atleast_2d(pts) @ rot.T + pose[:2]


@dataclass
class WorldConfig:
    """What a simulated mission runs in. Lengths in metres, angles in radians."""

    room: Room
    start: tuple[float, float] | None = None
    heading_rad: float | None = None
    seed: int = 0
    fs_hz: float = 96_000
    engine: Engine = "fast"
    footprint_radius_m: float = 0.15
    mic_clearance_m: float = 0.02
    odometry_error_frac: float = 0.0  # of distance travelled (1-sigma)
    odometry_heading_error_rad_per_m: float = 0.0  # 1-sigma heading drift per metre
    mic_position_error_m: float = 0.0  # uniform per axis (along, across its arm), fixed per microphone
    c_true_m_s: float | None = None  # the air's real speed of sound; default room.c
    mic_height_m: float = 0.5  # the acoustic plane (loudspeaker, microphones) above the floor: 3D rooms only
    air_absorption: bool = True  # pyroomacoustics' air absorption in 3D (engine pra)
    loudspeaker: Any = "ideal"  # its response (sim.transducers): "ideal", {"file": ...} or {"model": {...}}
    microphones: Any = "ideal"  # the capsules': one spec for the four, or a list of four


@dataclass
class Rendered:
    rirs: np.ndarray
    direct_peak: np.ndarray
    rotation_rad: float
    extensions_m: np.ndarray
    noise_keys: list[list[int]]  # one per sweep heard in place


@dataclass
class MoveOutcome:
    travelled_m: float
    contact: bool
    pose_true: np.ndarray
    odometry: np.ndarray


@dataclass
class World:
    """The simulator's state. Frames: the room frame; the robot's start frame is for the estimator."""

    config: WorldConfig
    pose: np.ndarray = field(init=False)
    odometry: np.ndarray = field(init=False)
    rotation_rad: float = field(init=False, default=0.0)
    extensions_m: np.ndarray = field(init=False)
    start_pose: np.ndarray = field(init=False)
    renders: int = field(init=False, default=0)
    _tail: tuple[tuple[float, ...], int] | None = field(init=False, default=None)  # (configuration, tail counter)
    _last: tuple[tuple[object, ...], np.ndarray, np.ndarray] | None = field(init=False, default=None)
    moves: int = field(init=False, default=0)
    mic_error: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        cfg = self.config
        self.room = cfg.room if cfg.c_true_m_s is None else replace(cfg.room, c=cfg.c_true_m_s)
        h = cfg.mic_height_m
        if not (isinstance(h, (int, float)) and math.isfinite(h)):
            raise RoomError(f"mic_height_m: must be a number of metres, got {h!r}")
        if self.room.height is not None and not (0.05 <= h <= self.room.height - 0.05):
            raise RoomError(
                f"mic_height_m: the microphone plane must lie inside the room's height, in [0.05, "
                f"{self.room.height - 0.05:.2f}] m, got {h}"
            )
        self.extensions_m = np.full(N_MICS, EXT_MIN_M)
        rng = self.stream("start")
        reach = self.config.footprint_radius_m + EXT_MAX_M + self.config.mic_clearance_m
        if cfg.start is None:
            lo, hi = self.room.corners.min(axis=0), self.room.corners.max(axis=0)
            for _ in range(100_000):
                p = rng.uniform(lo, hi)
                if self.room.contains(p[None], margin=reach)[0] and self.room.clear_of_furniture(p[None], reach)[0]:
                    break
            else:
                raise ValueError("room: no start pose fits the robot with its arms fully extended")
            xy = p
        else:
            xy = np.asarray(cfg.start, dtype=float)
            clearance = self.config.footprint_radius_m + EXT_MIN_M
            if not (
                self.room.contains(xy[None], margin=clearance)[0]
                and self.room.clear_of_furniture(xy[None], clearance)[0]
            ):
                raise ValueError(
                    f"start: ({float(xy[0]):g}, {float(xy[1]):g}) m is not inside the room with the robot's clearance"
                    " (walls and furniture)"
                )
        heading = rng.uniform(0, 2 * np.pi) if cfg.heading_rad is None else float(cfg.heading_rad)
        self.pose = np.array([xy[0], xy[1], heading])
        self.start_pose = self.pose.copy()
        self.odometry = np.zeros(3)  # robot start frame
        self.run_id = uuid.uuid4().hex[:12]  # this world's run: names its odometry frame, never seeds anything
        self.mic_error = self.stream("mic-error").uniform(-1, 1, size=(N_MICS, 2)) * cfg.mic_position_error_m
        self.responses = pair_responses(cfg.loudspeaker, cfg.microphones, float(cfg.fs_hz), N_MICS)

    @property
    def frame_id(self) -> str:
        """The odometry frame's name: the world's every option, hashed, and this world's run.

        A world made again, even from the same options, puts the robot back at its start: a mission
        that was somewhere else in the old one would resume from a pose the robot is not at (stop 6
        repeating stop 2's pose, 1.12 m away). So each world is a frame of its own, as a real base
        driver's odometry is (``odrive_can``: a new process, a new frame); the options stay in the
        name, so that a report can still tell which room it was."""
        cfg = self.config
        opts = {f.name: getattr(cfg, f.name) for f in fields(cfg) if f.name != "room"} | {"room": cfg.room.to_dict()}
        text = json.dumps(opts, sort_keys=True, default=repr)
        return f"sim-{hashlib.sha256(text.encode()).hexdigest()[:24]}-{self.run_id}"

    def stream(self, purpose: str, counter: int = 0) -> np.random.Generator:
        """An independent random stream for (seed, purpose, counter)."""
        key = [int(self.config.seed) & 0xFFFFFFFF, *purpose.encode(), int(counter)]
        return np.random.default_rng(np.random.SeedSequence(key))

    # --- robot geometry -------------------------------------------------------------
    def clearance_radius(self, extensions_m: np.ndarray | None = None) -> float:
        ext = self.extensions_m if extensions_m is None else extensions_m
        return max(self.config.footprint_radius_m, float(np.max(ext)) + self.config.mic_clearance_m)

    def mic_positions(self) -> np.ndarray:
        """True microphone positions in the room frame (including any mounting error).

        A capsule sits off its nominal place on its arm (along it: the extension's zero; across
        it: the mount), so the error turns with the arms: (along, across) in the arm's frame.
        """
        ang = self.rotation_rad + np.arange(N_MICS) * (np.pi / 2)
        c, s = np.cos(ang), np.sin(ang)
        along, across = self.mic_error[:, 0], self.mic_error[:, 1]
        err = np.stack([along * c - across * s, along * s + across * c], axis=1)
        return to_world(self.pose, mic_offsets(self.rotation_rad, self.extensions_m) + err)

    def fits(self, xy: np.ndarray, extensions_m: np.ndarray | None = None) -> bool:
        """Whether the robot, its arms at ``extensions_m``, clears every wall and piece of furniture at ``xy``."""
        pt, r = np.asarray(xy)[None], self.clearance_radius(extensions_m)
        return bool(self.room.contains(pt, margin=r)[0] and self.room.clear_of_furniture(pt, r)[0])

    # --- actuation -----------------------------------------------------------------
    def set_arms(self, rotation_rad: float, extensions_m: np.ndarray) -> bool:
        """Move the arms; refuses (returns False, nothing moves) if an arm would touch a wall."""
        ext = np.asarray(extensions_m, dtype=float)
        if not self.fits(self.pose[:2], ext):
            return False
        self.rotation_rad = float(rotation_rad)
        self.extensions_m = ext.copy()
        return True

    def move(self, dx_m: float, dy_m: float, dtheta_rad: float) -> MoveOutcome:
        """Relative move in the robot frame: turn to face the target, drive straight, turn to the final heading.

        The base stops at contact: the last position along the line where the
        footprint and the arms at their current extension clear every wall.
        """
        dist = math.hypot(dx_m, dy_m)
        direction = math.atan2(dy_m, dx_m) if dist > 0 else 0.0
        start = self.pose.copy()
        world_dir = start[2] + direction
        unit = np.array([math.cos(world_dir), math.sin(world_dir)])
        step = 1e-3
        frac = 1.0
        if dist > 0 and not self.fits(start[:2] + unit * dist):
            lo, hi = 0.0, dist
            n = int(dist / step) + 1
            for k in range(1, n + 1):
                if not self.fits(start[:2] + unit * min(k * step, dist)):
                    hi = min(k * step, dist)
                    lo = (k - 1) * step
                    break
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if self.fits(start[:2] + unit * mid) else (lo, mid)
            frac = lo / dist
        travelled = dist * frac
        contact = frac < 1.0
        turn = dtheta_rad if not contact else direction
        self.pose = np.array([*(start[:2] + unit * travelled), start[2] + turn])
        # odometry integrates the commanded motion as measured by the wheels, with error
        rng = self.stream("odometry", self.moves)
        self.moves += 1
        cfg = self.config
        meas_d = travelled * (1.0 + cfg.odometry_error_frac * rng.standard_normal())
        drift = cfg.odometry_heading_error_rad_per_m * travelled * rng.standard_normal()
        odo_dir = self.odometry[2] + direction
        self.odometry = np.array(
            [
                self.odometry[0] + meas_d * math.cos(odo_dir),
                self.odometry[1] + meas_d * math.sin(odo_dir),
                self.odometry[2] + turn + drift,
            ]
        )
        return MoveOutcome(travelled, contact, self.pose.copy(), self.odometry.copy())

    # --- acoustics -----------------------------------------------------------------
    def render(self, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free RIRs at the current pose and the direct-path peak per microphone (read-only).

        A sweep repeated without moving hears the same RIRs (the tail included), so the last
        render is reused: in noise a mission averages up to 16 sweeps per arm setting, and
        rendering each again was a third of a noisy trial's time for the same bits.
        """
        counter = self._tail_counter()
        assert self._tail is not None
        key = (*self._tail[0], duration_s, counter)
        if self._last is None or self._last[0] != key:
            mics = self.mic_positions()
            check_render(self.room, duration_s, mics.shape[0])
            src = self.pose[:2]
            rirs = render_rirs(
                self.room,
                src,
                mics,
                self.config.fs_hz,
                duration_s,
                self.config.engine,
                rng=self.stream("tail", counter),
                mic_height_m=self.config.mic_height_m if self.room.is_3d else None,
                air_absorption=self.config.air_absorption,
            )
            rirs = transducers.apply(rirs, self.responses)  # every engine's RIRs through the rig's transducers
            rirs.setflags(write=False)
            peak = direct_peak(self.room, src, mics)
            if self.responses is not None:  # the noise is set against the direct sound as the rig records it
                peak = peak * np.abs(self.responses).max(axis=1)
            peak.setflags(write=False)
            self._last = (key, rirs, peak)
        self.renders += 1
        return self._last[1], self._last[2]

    def _tail_counter(self) -> int:
        """The statistical tail is part of the room: a sweep repeated without moving hears the same
        one (only its noise is new), so averaging repeats cannot average the tail away."""
        here = (*self.pose.tolist(), self.rotation_rad, *self.extensions_m.tolist())
        if self._tail is None or self._tail[0] != here:
            self._tail = (here, self.renders)
        return self._tail[1]

    def render_measurement(self, duration_s: float, sweeps: int = 1) -> Rendered:
        """Everything a simulated audio device needs for ``sweeps`` sweeps in place, in one call (one
        round trip): the RIRs, heard alike by every sweep, and a noise seed for each sweep."""
        rirs, peak = self.render(duration_s)
        keys = [self.noise_key()]
        for _ in range(sweeps - 1):  # each sweep counts as a render, as if it had been asked for alone
            self.renders += 1
            keys.append(self.noise_key())
        return Rendered(rirs, peak, self.rotation_rad, self.extensions_m.copy(), keys)

    def noise_key(self) -> list[int]:
        """Seed of the noise of the sweep just rendered: a backend draws it where it runs,
        so a recording's noise need not cross the network and is the same in every process layout."""
        return [int(self.config.seed) & 0xFFFFFFFF, *b"noise", int(self.renders)]

    # --- the narrow port the sim backends use (a Zenoh client implements the same) ----------
    @property
    def fs_hz(self) -> float:
        return float(self.config.fs_hz)

    def arms_state(self, fresh: bool = True) -> tuple[float, np.ndarray]:
        """``fresh`` is for remote ports that may answer from the last command's reply."""
        return self.rotation_rad, self.extensions_m.copy()

    def odometry_pose(self) -> np.ndarray:
        return self.odometry.copy()

    def truth(self) -> dict[str, object]:
        """What reports may compare against (never the estimator)."""
        return {
            "room": self.room.to_dict(),
            "corners_start_frame": self.room_in_start_frame().tolist(),
            "start_pose": self.start_pose.tolist(),
            "pose": self.pose.tolist(),
            "height_m": self.room.height,
            "mic_height_m": self.config.mic_height_m if self.room.is_3d else None,
        }

    # --- truth ---------------------------------------------------------------------
    def image_sources(self, max_order: int = 2) -> list[ImageSource]:
        """The plan's images (in a 3D room: their (x, y), as ``image_sources_3d`` combines them)."""
        return image_sources(self.room, self.pose[:2], self.mic_positions(), max_order)

    def image_sources_3d(self, max_order: int = 2) -> list[ImageSource3D]:
        """Every image of the prism, z relative to the acoustic plane, with the surfaces it reflects on."""
        return image_sources_3d(self.room, self.pose[:2], self.mic_positions(), self.config.mic_height_m, max_order)

    def room_in_start_frame(self) -> np.ndarray:
        """The true corners in the robot's start frame (where the estimator maps)."""
        c, s = math.cos(self.start_pose[2]), math.sin(self.start_pose[2])
        rel = self.room.corners - self.start_pose[:2]
        return rel @ np.array([[c, -s], [s, c]])


def create(options: dict[str, object]) -> World:
    """Entry-point factory (``world.sim``): a World from plain options.

    ``room``: ``{"corners": [[x, y], ...], "rt60"?, "c"?, "height"?}``; ``start``: [x, y];
    ``heading_deg``; ``seed``; ``fs_hz``; ``engine``; and the error-model fields of WorldConfig.
    """
    opts = dict(options)
    room = opts.pop("room")
    room = room if isinstance(room, Room) else Room.from_dict(room)  # type: ignore[arg-type]
    heading = opts.pop("heading_deg", None)
    start = opts.pop("start", None)
    cfg = WorldConfig(
        room=room,
        start=None if start is None else (float(start[0]), float(start[1])),  # type: ignore[index]
        heading_rad=None if heading is None else math.radians(float(heading)),  # type: ignore[arg-type]
        **opts,  # type: ignore[arg-type]
    )
    return World(cfg)
