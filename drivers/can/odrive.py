"""The host side of ODrive CAN Simple: one bus, several axes, their last heartbeat and estimates.

Any python-can interface (socketcan, pcan, slcan, virtual, ...) by name. Every
frame on the bus can be logged to a file python-can reads (``.log`` is candump's
format, ``.asc`` Vector's).

Safety lives partly on the controllers: ``arm`` sets each axis' firmware
velocity and current limits (``Set_Limits``), and a feeder thread sends a
frame to every axis each ``watchdog_feed_s`` so that an ODrive configured with
``axis.config.enable_watchdog`` (any received frame feeds it) stops its axis
by itself if this process dies or hangs mid-motion. ``halt`` (the emergency
stop) sends ``Estop`` to every axis and makes a ``move_to`` in progress give up
at once.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import can
from pydantic import BaseModel, ConfigDict, Field

from drivers.can import cansimple as cs
from roomhear_svc.contracts.lifecycle import LifecycleBackend

T = TypeVar("T")


class AxisFault(RuntimeError):
    """An axis cannot do what was asked: the ODrive error code, or a timeout, in the message."""

    def __init__(self, node_id: int, message: str, code: int = 0) -> None:
        super().__init__(f"axis {node_id}: {message}")
        self.node_id = node_id
        self.code = code


@dataclass
class AxisStatus:
    last_heartbeat: float = 0.0
    heartbeat: cs.Heartbeat | None = None
    estimates: tuple[float, float] | None = None
    estimates_at: float = 0.0
    event: threading.Event = field(default_factory=threading.Event)


class ODriveBus:
    def __init__(
        self,
        interface: str,
        channel: str,
        node_ids: list[int],
        bitrate: int | None = None,
        log_file: str | None = None,
        reply_timeout_s: float = 0.1,
        heartbeat_timeout_s: float = 0.5,
        watchdog_feed_s: float | None = None,
    ) -> None:
        kw: dict[str, Any] = {"bitrate": bitrate} if bitrate and interface != "virtual" else {}
        self.bus = can.Bus(interface=interface, channel=channel, receive_own_messages=bool(log_file), **kw)
        self.status = {n: AxisStatus() for n in node_ids}
        self.reply_timeout_s = reply_timeout_s
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self._lock = threading.Lock()
        listeners: list[can.Listener] = [_Callback(self._on_message)]
        self._logger = can.Logger(log_file) if log_file else None
        if self._logger is not None:
            listeners.append(self._logger)
        self.notifier = can.Notifier(self.bus, listeners)
        self.started = time.monotonic()
        self.halted = threading.Event()
        self._closing = threading.Event()
        self._feeder: threading.Thread | None = None
        if watchdog_feed_s:
            self._feeder = threading.Thread(target=self._feed, args=(watchdog_feed_s,), name="odrive-feed", daemon=True)
            self._feeder.start()

    def _feed(self, period_s: float) -> None:
        """Keep the controllers' watchdogs fed: a request nobody waits for (bus voltage) to every axis."""
        while not self._closing.wait(period_s):
            for n in self.status:
                # a bus error shows up in the next command; the feeder must not die of it
                with contextlib.suppress(AxisFault):
                    self.send(n, cs.GET_VBUS_VOLTAGE, remote=True)

    def _on_message(self, msg: can.Message) -> None:
        if not msg.is_rx or msg.is_extended_id:
            return  # our own frames (seen only for the log)
        node, cmd = cs.split_id(msg.arbitration_id)
        st = self.status.get(node)
        if st is None:
            return
        now = time.monotonic()
        with self._lock:
            if cmd == cs.HEARTBEAT:
                st.heartbeat = cs.Heartbeat.decode(bytes(msg.data))
                st.last_heartbeat = now
            elif cmd == cs.GET_ENCODER_ESTIMATES and not msg.is_remote_frame:
                st.estimates = cs.decode_estimates(bytes(msg.data))
                st.estimates_at = now
                st.event.set()

    def send(self, node_id: int, cmd: int, data: bytes = b"", remote: bool = False) -> None:
        msg = can.Message(
            arbitration_id=cs.frame_id(node_id, cmd),
            data=data if not remote else None,
            dlc=8 if remote else len(data),
            is_extended_id=False,
            is_remote_frame=remote,
        )
        try:
            self.bus.send(msg, timeout=self.reply_timeout_s)
        except can.CanError as exc:
            raise AxisFault(node_id, f"CAN bus error on send: {exc}") from exc

    def estimates(self, node_id: int, attempts: int = 3) -> tuple[float, float]:
        """Ask for and wait for one encoder estimate (position in turns, velocity in turns/s).

        A lost frame is asked for again (``attempts`` in all); only then is it a frame timeout.
        """
        st = self.status[node_id]
        for _ in range(attempts):
            st.event.clear()
            self.send(node_id, cs.GET_ENCODER_ESTIMATES, remote=True)
            if st.event.wait(self.reply_timeout_s):
                with self._lock:
                    assert st.estimates is not None
                    return st.estimates
        raise AxisFault(
            node_id,
            f"no encoder estimate in {attempts} requests of {self.reply_timeout_s * 1000:.0f} ms (frame timeout)",
        )

    def heartbeat(self, node_id: int) -> cs.Heartbeat:
        """The last heartbeat; an AxisFault if it is older than the heartbeat timeout."""
        st = self.status[node_id]
        with self._lock:
            hb, age = st.heartbeat, time.monotonic() - st.last_heartbeat
        if hb is None or age > self.heartbeat_timeout_s:
            raise AxisFault(node_id, f"no heartbeat for {age:.2f} s (timeout {self.heartbeat_timeout_s} s)")
        return hb

    def wait_heartbeats(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        for n in self.status:
            while self.status[n].heartbeat is None:
                if time.monotonic() > deadline:
                    raise AxisFault(n, f"no heartbeat within {timeout_s} s of start-up: is the axis powered?")
                time.sleep(0.005)

    def arm(self, node_id: int, vel: float, accel: float, current_limit_a: float = 10.0) -> None:
        """Position control with trapezoidal trajectories, closed loop; the firmware's own limits set first."""
        self.send(node_id, cs.SET_LIMITS, cs.set_limits(VEL_LIMIT_MARGIN * vel, current_limit_a))
        self.send(
            node_id, cs.SET_CONTROLLER_MODE, cs.set_controller_mode(cs.CONTROL_MODE_POSITION, cs.INPUT_MODE_TRAP_TRAJ)
        )
        self.send(node_id, cs.SET_TRAJ_VEL_LIMIT, cs.set_traj_vel_limit(vel))
        self.send(node_id, cs.SET_TRAJ_ACCEL_LIMITS, cs.set_traj_accel_limits(accel, accel))
        self.send(node_id, cs.SET_AXIS_STATE, cs.set_axis_state(cs.AXIS_STATE_CLOSED_LOOP_CONTROL))

    def clear_errors(self, node_id: int) -> None:
        self.send(node_id, cs.CLEAR_ERRORS)

    def recover(
        self, node_id: int, vel: float, accel: float, timeout_s: float = 1.0, current_limit_a: float = 10.0
    ) -> None:
        """Clear errors and re-arm; wait for a heartbeat sent after that saying all is well."""
        self.clear_errors(node_id)
        self.arm_and_wait(node_id, vel, accel, timeout_s, current_limit_a)

    def arm_and_wait(
        self, node_id: int, vel: float, accel: float, timeout_s: float = 1.0, current_limit_a: float = 10.0
    ) -> None:
        sent = time.monotonic()
        self.arm(node_id, vel, accel, current_limit_a)
        st = self.status[node_id]
        while time.monotonic() - sent < timeout_s:
            with self._lock:
                hb, at = st.heartbeat, st.last_heartbeat
            if (
                at > sent + 1e-3
                and hb is not None
                and not hb.axis_error
                and hb.axis_state == cs.AXIS_STATE_CLOSED_LOOP_CONTROL
            ):
                return
            time.sleep(0.005)
        hb = self.heartbeat(node_id)
        raise AxisFault(
            node_id,
            f"could not re-arm: ODrive error {cs.error_names(hb.axis_error)} "
            f"(0x{hb.axis_error:x}), state {hb.axis_state}",
            hb.axis_error,
        )

    def estop(self, node_id: int) -> None:
        self.send(node_id, cs.ESTOP)

    def halt(self) -> None:
        """Emergency stop: every axis, now; a move in progress raises. Cleared by ``rearm``."""
        self.halted.set()
        errors = []
        for n in self.status:
            try:
                self.estop(n)
            except AxisFault as exc:
                errors.append(str(exc))
        if errors:
            raise AxisFault(-1, "estop not sent to every axis: " + "; ".join(errors))

    def rearm(self, vel: dict[int, float], accel: float, current_limit_a: float = 10.0) -> None:
        """After an emergency stop or a fault: clear every axis' errors and arm it again."""
        self.halted.clear()
        for n in self.status:
            self.clear_errors(n)
            self.arm_and_wait(n, vel[n], accel, 2.0, current_limit_a)

    def move_to(self, targets: dict[int, float], timeout_s: float, tol_turns: float = 2e-4) -> dict[int, float]:
        """Send position setpoints and wait until every axis has stopped; returns where each stopped.

        An axis is done at its target, or when a heartbeat sent after the
        setpoint says its trajectory is done while it stands still short of it
        (a wheel against an obstacle): the caller compares. Errors and
        timeouts are faults.
        """
        sent = time.monotonic()
        for n, p in targets.items():
            self.send(n, cs.SET_INPUT_POS, cs.set_input_pos(p))
        deadline = sent + timeout_s
        pending = dict(targets)
        final: dict[int, float] = {}
        time.sleep(0.002)
        while pending:
            if self.halted.is_set():
                n = next(iter(pending))
                raise AxisFault(n, "emergency stop", cs.AXIS_ERROR_ESTOP_REQUESTED)
            for n in list(pending):
                hb = self.heartbeat(n)
                if hb.axis_error:
                    raise AxisFault(
                        n, f"ODrive error {cs.error_names(hb.axis_error)} (0x{hb.axis_error:x})", hb.axis_error
                    )
                pos, vel = self.estimates(n)
                with self._lock:
                    fresh = self.status[n].last_heartbeat > sent + 0.005
                if abs(vel) < 1e-3 and (abs(pos - pending[n]) <= tol_turns or (fresh and hb.trajectory_done)):
                    final[n] = pos
                    del pending[n]
            if pending:
                if time.monotonic() > deadline:
                    n = next(iter(pending))
                    raise AxisFault(n, f"did not reach its target within {timeout_s} s")
                time.sleep(0.002)
        return final

    def close(self) -> None:
        self._closing.set()
        if self._feeder is not None:
            self._feeder.join(1.0)
        self.notifier.stop()
        if self._logger is not None:
            self._logger.stop()
        self.bus.shutdown()


VEL_LIMIT_MARGIN = 1.25  # the firmware's velocity limit over the trajectory speed (it trips on overshoot)


def check_speed(field: str, turns_s: float, per_turn: float, limit_name: str, limit: float, unit: str) -> None:
    """Refuse a trajectory speed (motor turns/s) whose motion (``per_turn`` of it each turn) exceeds a limit."""
    speed = turns_s * per_turn
    if speed > limit + 1e-12:
        raise ValueError(
            f"{field}: {turns_s} turns/s moves it at {speed:.3f} {unit}, over {limit_name} = {limit:.3f} "
            f"(allowed: <= {limit / per_turn:.2f} turns/s)"
        )


class CanBusOptions(BaseModel):
    """What every ODrive CAN backend's rig section holds besides its geometry."""

    model_config = ConfigDict(extra="forbid")
    interface: str = Field("virtual", description="any python-can interface: socketcan, pcan, slcan, virtual, ...")
    channel: str = "roomhear"
    bitrate: int | None = Field(1_000_000, gt=0)
    traj_vel_turns_s: float = Field(4.0, gt=0)
    traj_accel_turns_s2: float = Field(8.0, gt=0)
    move_timeout_s: float = Field(20.0, gt=0)
    reply_timeout_s: float = Field(0.1, gt=0)
    heartbeat_timeout_s: float = Field(0.5, gt=0)
    current_limit_a: float = Field(10.0, gt=0, le=60, description="motor current limit set on every axis")
    watchdog_feed_s: float | None = Field(
        0.1, gt=0, le=1.0, description="feed the ODrives' watchdogs this often (None: no feeding)"
    )
    can_log: str | None = Field(None, description="log every frame: .log (candump) or .asc (Vector)")


def open_bus(opts: CanBusOptions, node_ids: list[int]) -> ODriveBus:
    """Open the bus the options describe and wait for every axis' heartbeat; nothing is armed."""
    bus = ODriveBus(
        opts.interface,
        opts.channel,
        node_ids,
        opts.bitrate,
        opts.can_log,
        opts.reply_timeout_s,
        opts.heartbeat_timeout_s,
        opts.watchdog_feed_s,
    )
    try:
        bus.wait_heartbeats(5.0)
    except Exception:
        bus.close()
        raise
    return bus


def arm_all(bus: ODriveBus, opts: CanBusOptions, vel: dict[int, float]) -> None:
    """Closed-loop position control on every axis (``vel``: each one's trajectory speed)."""
    for n, v in vel.items():
        bus.arm_and_wait(n, v, opts.traj_accel_turns_s2, 2.0, opts.current_limit_a)


def disarm_all(bus: ODriveBus) -> None:
    """Every axis idle: the motors let go (the arms' lead screws and the wheels hold by friction)."""
    for n in bus.status:
        bus.send(n, cs.SET_AXIS_STATE, cs.set_axis_state(cs.AXIS_STATE_IDLE))


class _Callback(can.Listener):
    def __init__(self, f: object) -> None:
        self.f = f

    def on_message_received(self, msg: can.Message) -> None:
        self.f(msg)  # type: ignore[operator]


class ODriveAxes(LifecycleBackend):
    """A backend of ODrive axes on one bus, its lifecycle: configure opens the bus and waits for every
    axis' heartbeat, activate arms them, deactivate sets them idle, halt is the bus' estop, recover
    clears and re-arms. ``vel``: each node's trajectory speed."""

    def __init__(self, opts: CanBusOptions, vel: dict[int, float], what: str) -> None:
        self.o = opts
        self.nodes = list(vel)
        self.vel = vel
        self._what = what
        self._bus: ODriveBus | None = None

    @property
    def bus(self) -> ODriveBus:
        if self._bus is None:
            raise RuntimeError(f"the {self._what}' CAN bus is not open: configure the backend first")
        return self._bus

    def commanded(self, verb: str, run: Callable[[], T]) -> T:
        """``run`` as the command ``verb``: refused unless active; an axis fault leaves it in ``fault``,
        a success after one clears it."""
        self.require_active(verb)
        try:
            out = run()
        except AxisFault:
            self.mark_fault()
            raise
        self.mark_clear()
        return out

    def on_configure(self) -> None:
        self._bus = open_bus(self.o, self.nodes)

    def on_activate(self) -> None:
        arm_all(self.bus, self.o, self.vel)

    def on_deactivate(self) -> None:
        disarm_all(self.bus)

    def on_halt(self) -> None:
        """Emergency stop (from any thread, even while a command runs)."""
        self.bus.halt()

    def on_recover(self) -> None:
        self.bus.rearm(self.vel, self.o.traj_accel_turns_s2, self.o.current_limit_a)

    def on_close(self) -> None:
        if self._bus is not None:
            self._bus.close()
            self._bus = None
