"""Arms on ODrive axes over CAN: one turret axis and four extension axes (lead screws).

rotation_rad = 2 pi * turret_turns / turret_gear_ratio
extension_m  = extension_zero_m + extension_turns * lead_m_per_turn

Lifecycle: ``configure`` opens the bus and waits for every axis' heartbeat,
``activate`` arms them, ``deactivate`` sets them idle. Against simulated axes
(rig ``sim-can.toml``) this same class runs under ``odrive_can_sim``.
"""

from __future__ import annotations

import math
from typing import Any

from pydantic import Field, model_validator

from drivers.can import cansimple as cs
from drivers.can.odrive import AxisFault, CanBusOptions, ODriveAxes, check_speed
from roomhear_svc.contracts.messages import EXTENSION_MIN_M, ArmsSet, ArmsState


class ArmsCanOptions(CanBusOptions):
    channel: str = "roomhear-arms"
    turret_node: int = Field(0, ge=0, le=63)
    extension_nodes: list[int] = Field([1, 2, 3, 4], min_length=4, max_length=4)
    turret_gear_ratio: float = Field(20.0, gt=0, description="motor turns per turret turn")
    lead_m_per_turn: float = Field(0.004, gt=0, description="lead-screw travel per motor turn")
    extension_zero_m: float = Field(EXTENSION_MIN_M, ge=0, description="extension at encoder zero")
    traj_vel_turns_s: float = Field(40.0, gt=0, description="extension axes' trajectory speed")
    turret_traj_vel_turns_s: float = Field(8.0, gt=0, description="the turret axis' trajectory speed")
    traj_accel_turns_s2: float = Field(200.0, gt=0)
    move_timeout_s: float = Field(20.0, gt=0)
    max_extension_speed_m_s: float = Field(0.2, gt=0, le=0.5, description="the arms' speed limit")
    max_turret_speed_rad_s: float = Field(math.pi, gt=0, le=2 * math.pi, description="the turret's speed limit")

    @model_validator(mode="after")
    def _within_speed_limits(self) -> ArmsCanOptions:
        check_speed(
            "traj_vel_turns_s", self.traj_vel_turns_s, self.lead_m_per_turn,
            "max_extension_speed_m_s", self.max_extension_speed_m_s, "m/s",
        )  # fmt: skip
        check_speed(
            "turret_traj_vel_turns_s", self.turret_traj_vel_turns_s, 2 * math.pi / self.turret_gear_ratio,
            "max_turret_speed_rad_s", self.max_turret_speed_rad_s, "rad/s",
        )  # fmt: skip
        return self


class ArmsODrive(ODriveAxes):
    o: ArmsCanOptions

    def __init__(self, opts: ArmsCanOptions) -> None:
        vel = {opts.turret_node: opts.turret_traj_vel_turns_s} | dict.fromkeys(
            opts.extension_nodes, opts.traj_vel_turns_s
        )
        super().__init__(opts, vel, "arms")

    # --- unit conversion -------------------------------------------------------------
    def _turns(self, rotation_rad: float, extensions_m: list[float]) -> dict[int, float]:
        o = self.o
        t = {o.turret_node: rotation_rad / (2 * math.pi) * o.turret_gear_ratio}
        for n, e in zip(o.extension_nodes, extensions_m, strict=True):
            t[n] = (e - o.extension_zero_m) / o.lead_m_per_turn
        return t

    def _state_from(self, turns: dict[int, float], ok: bool = True, detail: str = "") -> ArmsState:
        o = self.o
        rot = turns[o.turret_node] / o.turret_gear_ratio * 2 * math.pi
        ext = [o.extension_zero_m + turns[n] * o.lead_m_per_turn for n in o.extension_nodes]
        return ArmsState(rotation_rad=rot, extensions_m=ext, ok=ok, detail=detail)

    # --- the Arms protocol -------------------------------------------------------------
    def set(self, cmd: ArmsSet) -> ArmsState:
        return self.commanded("set", lambda: self._set(cmd))

    def _set(self, cmd: ArmsSet) -> ArmsState:
        for n in self.nodes:  # a limit switch from the last move is cleared by the next command
            hb = self.bus.heartbeat(n)
            if hb.axis_error & ~(cs.AXIS_ERROR_MAX_ENDSTOP_PRESSED | cs.AXIS_ERROR_MIN_ENDSTOP_PRESSED):
                raise AxisFault(
                    n,
                    f"ODrive error {cs.error_names(hb.axis_error)} (0x{hb.axis_error:x}); clear it first",
                    hb.axis_error,
                )
            if hb.axis_error or hb.axis_state != cs.AXIS_STATE_CLOSED_LOOP_CONTROL:
                self.bus.recover(n, self.vel[n], self.o.traj_accel_turns_s2, current_limit_a=self.o.current_limit_a)
        try:
            self.bus.move_to(self._turns(cmd.rotation_rad, cmd.extensions_m), self.o.move_timeout_s)
        except AxisFault as exc:
            self.stop()  # whatever went wrong with one axis, the others hold where they are
            if exc.code & (cs.AXIS_ERROR_MAX_ENDSTOP_PRESSED | cs.AXIS_ERROR_MIN_ENDSTOP_PRESSED):
                return self._state_from(self._read(), ok=False, detail=f"{exc}: an arm would touch a wall; stopped")
            raise
        return self.state()

    def _read(self) -> dict[int, float]:
        return {n: self.bus.estimates(n)[0] for n in self.nodes}

    def state(self) -> ArmsState:
        return self._state_from(self._read())

    def stop(self) -> None:
        """Hold where the axes are now."""
        for n, p in self._read().items():
            self.bus.send(n, cs.SET_INPUT_POS, cs.set_input_pos(p))


def create(options: dict[str, Any]) -> ArmsODrive:
    return ArmsODrive(ArmsCanOptions(**options))
