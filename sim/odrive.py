"""Simulated ODrive controllers answering CAN Simple frames on a python-can bus.

An independent implementation of the published protocol (the DBC in
shared/reference and ODrive's 0.5.x documentation), so that the CAN driver is
tested against a second reading of the spec, not against itself. Each axis
follows trapezoidal trajectories in position/trap-traj mode, sends heartbeats,
answers encoder-estimate requests, and can be made to fail on purpose.

``time_scale`` runs the axes' clocks faster than real time (CI missions would
otherwise spend most of their time watching arms turn). Two hooks tie the
axes to a simulated world: ``on_setpoint(node, start, target)`` sees every
new target, may ``retarget`` an axis (a wheel blocked by a wall) or refuse
the move by returning an axis error code (a limit switch: how the world keeps
the arms off the walls); ``on_done(node, target)`` sees every finished move.

``watchdog_timeout_s`` models ``axis.config.enable_watchdog``: an armed axis
that receives no frame for that long (real time: it guards against a host
that stopped talking) disarms with WATCHDOG_TIMER_EXPIRED where it is.
"""

from __future__ import annotations

import contextlib
import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can

# protocol numbers (CAN Simple, fw 0.5.x)
HEARTBEAT, ESTOP, SET_AXIS_STATE, GET_ENCODER_ESTIMATES = 0x01, 0x02, 0x07, 0x09
SET_CONTROLLER_MODE, SET_INPUT_POS, SET_LIMITS = 0x0B, 0x0C, 0x0F
SET_TRAJ_VEL_LIMIT, SET_TRAJ_ACCEL_LIMITS, CLEAR_ERRORS = 0x11, 0x12, 0x18
IDLE, CLOSED_LOOP = 1, 8
ERR_INVALID_STATE, ERR_WATCHDOG, ERR_ESTOP = 0x1, 0x800, 0x4000


@dataclass
class Trajectory:
    t0: float
    p0: float
    p1: float
    v: float
    a: float

    def at(self, t: float) -> tuple[float, float, bool]:
        """Position, velocity and done-flag of a symmetric trapezoidal move at time t."""
        d = abs(self.p1 - self.p0)
        s = 1.0 if self.p1 >= self.p0 else -1.0
        if d == 0:
            return self.p1, 0.0, True
        t_acc = self.v / self.a
        if d < self.v * t_acc:  # triangular
            t_acc = math.sqrt(d / self.a)
            vmax, t_flat = self.a * t_acc, 0.0
        else:
            vmax, t_flat = self.v, (d - self.v * t_acc) / self.v
        tau = t - self.t0
        total = 2 * t_acc + t_flat
        if tau >= total:
            return self.p1, 0.0, True
        if tau < t_acc:
            x, v = 0.5 * self.a * tau**2, self.a * tau
        elif tau < t_acc + t_flat:
            x, v = 0.5 * self.a * t_acc**2 + vmax * (tau - t_acc), vmax
        else:
            r = total - tau
            x, v = d - 0.5 * self.a * r**2, self.a * r
        return self.p0 + s * x, s * v, False


@dataclass
class SimAxis:
    node_id: int
    pos: float = 0.0
    state: int = IDLE
    error: int = 0
    control_mode: int = 0
    input_mode: int = 0
    vel_limit: float = 10.0
    traj_vel: float = 2.0
    traj_accel: float = 4.0
    traj: Trajectory | None = None
    faults: set[str] = field(default_factory=set)  # "heartbeat", "reply", "stuck"
    last_frame: float = 0.0  # real time of the last frame received (the watchdog's feed)

    def sample(self, now: float) -> tuple[float, float, bool]:
        if self.traj is None:
            return self.pos, 0.0, True
        p, v, done = self.traj.at(now)
        return p, v, done


class SimulatedODrives:
    """Axes on ``channel`` of python-can ``interface`` (``virtual`` in CI), in a thread of their own."""

    def __init__(
        self,
        node_ids: list[int],
        channel: str,
        interface: str = "virtual",
        time_scale: float = 1.0,
        heartbeat_period_s: float = 0.1,
        on_done: Callable[[int, float], int] | None = None,
        initial: dict[int, float] | None = None,
        on_setpoint: Callable[[int, float, float], int | None] | None = None,
        watchdog_timeout_s: float | None = None,
    ) -> None:
        self.axes = {n: SimAxis(n, pos=(initial or {}).get(n, 0.0)) for n in node_ids}
        self.bus = can.Bus(interface=interface, channel=channel)
        self.time_scale = time_scale
        self.heartbeat_period_s = heartbeat_period_s
        self.on_done = on_done
        self.on_setpoint = on_setpoint
        self.watchdog_timeout_s = watchdog_timeout_s
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="sim-odrive", daemon=True)
        self._thread.start()

    # --- clock and faults -------------------------------------------------------------
    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.time_scale

    def inject(self, node_id: int, fault: str, code: int = 0) -> None:
        """``heartbeat`` (stop sending), ``reply`` (ignore requests), ``stuck`` (never arrive),
        ``error`` (raise axis error ``code`` and disarm)."""
        with self._lock:
            ax = self.axes[node_id]
            if fault == "error":
                self._freeze(ax)
                ax.error |= code
                ax.state = IDLE
            else:
                ax.faults.add(fault)

    def heal(self, node_id: int) -> None:
        with self._lock:
            self.axes[node_id].faults.clear()

    def retarget(self, node_id: int, target: float) -> None:
        """Change where a moving axis will stop (called from the hooks, on the controller thread)."""
        with self._lock:
            ax = self.axes[node_id]
            if ax.traj is not None:
                ax.traj = Trajectory(ax.traj.t0, ax.traj.p0, target, ax.traj.v, ax.traj.a)

    def position(self, node_id: int) -> float:
        with self._lock:
            return self.axes[node_id].sample(self.now())[0]

    # --- the controller loop ------------------------------------------------------------
    def _freeze(self, ax: SimAxis) -> None:
        ax.pos = ax.sample(self.now())[0]
        ax.traj = None

    def _send(self, node: int, cmd: int, data: bytes) -> None:
        with contextlib.suppress(can.CanError):  # a controller does not crash on a full bus
            self.bus.send(can.Message(arbitration_id=(node << 5) | cmd, data=data, is_extended_id=False))

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.002)
            with self._lock:
                if msg is not None:
                    self._handle(msg)
                self._advance()
                t = time.monotonic()
                if t >= next_hb:
                    next_hb = t + self.heartbeat_period_s
                    for ax in self.axes.values():
                        if "heartbeat" not in ax.faults:
                            _, _, done = ax.sample(self.now())
                            b7 = 0x80 if done else 0
                            self._send(ax.node_id, HEARTBEAT, struct.pack("<IBBBB", ax.error, ax.state, 0, 0, b7))

    def _advance(self) -> None:
        now = self.now()
        real = time.monotonic()
        for ax in self.axes.values():
            wd = self.watchdog_timeout_s
            if wd is not None and ax.state == CLOSED_LOOP and real - ax.last_frame > wd:
                self._freeze(ax)
                ax.error |= ERR_WATCHDOG
                ax.state = IDLE
            if ax.traj is None or "stuck" in ax.faults:
                continue
            p, _, done = ax.sample(now)
            if done:
                target = ax.traj.p1
                ax.traj = None
                refused = self.on_done(ax.node_id, target) if self.on_done else 0
                if refused:  # a limit switch: the axis disarms where the move began
                    ax.error |= refused
                    ax.state = IDLE
                else:
                    ax.pos = target

    def _handle(self, msg: can.Message) -> None:
        node, cmd = msg.arbitration_id >> 5, msg.arbitration_id & 0x1F
        ax = self.axes.get(node)
        if ax is None or msg.is_extended_id:
            return
        data = bytes(msg.data)
        ax.last_frame = time.monotonic()  # any frame to the axis feeds its watchdog
        if cmd == ESTOP:
            self._freeze(ax)
            ax.error |= ERR_ESTOP
            ax.state = IDLE
        elif cmd == CLEAR_ERRORS:
            ax.error = 0
        elif cmd == SET_AXIS_STATE:
            (req,) = struct.unpack("<I", data[:4])
            if req == CLOSED_LOOP and ax.error:
                ax.error |= ERR_INVALID_STATE
            elif req in (IDLE, CLOSED_LOOP):
                if req == IDLE:
                    self._freeze(ax)
                ax.state = req
        elif cmd == SET_CONTROLLER_MODE:
            ax.control_mode, ax.input_mode = struct.unpack("<II", data[:8])
        elif cmd == SET_LIMITS:
            ax.vel_limit, _ = struct.unpack("<ff", data[:8])
        elif cmd == SET_TRAJ_VEL_LIMIT:
            (ax.traj_vel,) = struct.unpack("<f", data[:4])
        elif cmd == SET_TRAJ_ACCEL_LIMITS:
            ax.traj_accel, _ = struct.unpack("<ff", data[:8])
        elif cmd == SET_INPUT_POS:
            (target,) = struct.unpack("<f", data[:4])
            if ax.state != CLOSED_LOOP or ax.error:
                return  # a disarmed axis ignores setpoints, as the firmware does
            p = ax.sample(self.now())[0]
            ax.pos = p
            v = min(ax.traj_vel, ax.vel_limit)
            ax.traj = Trajectory(self.now(), p, target, v, ax.traj_accel)
            refused = self.on_setpoint(node, p, target) if self.on_setpoint else 0
            if refused:  # a limit switch on the way: the axis disarms before it moves
                ax.traj = None
                ax.error |= refused
                ax.state = IDLE
        elif cmd == GET_ENCODER_ESTIMATES:
            if "reply" in ax.faults:
                return
            p, v, _ = ax.sample(self.now())
            self._send(node, GET_ENCODER_ESTIMATES, struct.pack("<ff", p, v))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.bus.shutdown()
