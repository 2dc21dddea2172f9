"""ODrive CAN Simple (firmware 0.5.x), as in ``shared/reference/odrive-cansimple.dbc``.

Frame id = ``node_id << 5 | cmd_id`` (standard 11-bit), little-endian payloads.
Heartbeat (0.5.3+): bytes 0-3 axis error, byte 4 axis state, byte 5 bit 0 motor
error flag, byte 6 bit 0 encoder error flag, byte 7 bit 0 controller error
flag, byte 7 bit 7 trajectory done. Pure functions: no bus here.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

HEARTBEAT = 0x01
ESTOP = 0x02
GET_MOTOR_ERROR = 0x03
GET_ENCODER_ERROR = 0x04
SET_AXIS_STATE = 0x07
GET_ENCODER_ESTIMATES = 0x09
SET_CONTROLLER_MODE = 0x0B
SET_INPUT_POS = 0x0C
SET_INPUT_VEL = 0x0D
SET_LIMITS = 0x0F
SET_TRAJ_VEL_LIMIT = 0x11
SET_TRAJ_ACCEL_LIMITS = 0x12
REBOOT = 0x16
GET_VBUS_VOLTAGE = 0x17
CLEAR_ERRORS = 0x18

AXIS_STATE_IDLE = 1
AXIS_STATE_CLOSED_LOOP_CONTROL = 8
CONTROL_MODE_POSITION = 3
INPUT_MODE_TRAP_TRAJ = 5

# axis error bits (fw 0.5.x)
AXIS_ERROR_NONE = 0x0
AXIS_ERROR_INVALID_STATE = 0x1
AXIS_ERROR_MOTOR_FAILED = 0x40
AXIS_ERROR_ENCODER_FAILED = 0x100
AXIS_ERROR_CONTROLLER_FAILED = 0x200
AXIS_ERROR_WATCHDOG_TIMER_EXPIRED = 0x800
AXIS_ERROR_MIN_ENDSTOP_PRESSED = 0x1000
AXIS_ERROR_MAX_ENDSTOP_PRESSED = 0x2000
AXIS_ERROR_ESTOP_REQUESTED = 0x4000

AXIS_ERROR_NAMES = {
    AXIS_ERROR_INVALID_STATE: "INVALID_STATE",
    AXIS_ERROR_MOTOR_FAILED: "MOTOR_FAILED",
    AXIS_ERROR_ENCODER_FAILED: "ENCODER_FAILED",
    AXIS_ERROR_CONTROLLER_FAILED: "CONTROLLER_FAILED",
    AXIS_ERROR_WATCHDOG_TIMER_EXPIRED: "WATCHDOG_TIMER_EXPIRED",
    AXIS_ERROR_MIN_ENDSTOP_PRESSED: "MIN_ENDSTOP_PRESSED",
    AXIS_ERROR_MAX_ENDSTOP_PRESSED: "MAX_ENDSTOP_PRESSED",
    AXIS_ERROR_ESTOP_REQUESTED: "ESTOP_REQUESTED",
}


def error_names(code: int) -> str:
    names = [n for bit, n in AXIS_ERROR_NAMES.items() if code & bit]
    rest = code & ~sum(AXIS_ERROR_NAMES)
    if rest:
        names.append(hex(rest))
    return "|".join(names) or "NONE"


def frame_id(node_id: int, cmd_id: int) -> int:
    if not 0 <= node_id < 64:
        raise ValueError(f"node_id: must be in [0, 63], got {node_id}")
    return (node_id << 5) | cmd_id


def split_id(arbitration_id: int) -> tuple[int, int]:
    return arbitration_id >> 5, arbitration_id & 0x1F


def set_axis_state(state: int) -> bytes:
    return struct.pack("<I", state) + bytes(4)


def set_controller_mode(control_mode: int, input_mode: int) -> bytes:
    return struct.pack("<II", control_mode, input_mode)


def set_input_pos(pos_turns: float, vel_ff: float = 0.0, torque_ff: float = 0.0) -> bytes:
    return struct.pack("<fhh", pos_turns, int(round(vel_ff * 1000)), int(round(torque_ff * 1000)))


def set_limits(vel_limit: float, current_limit: float) -> bytes:
    return struct.pack("<ff", vel_limit, current_limit)


def set_traj_vel_limit(vel: float) -> bytes:
    return struct.pack("<f", vel) + bytes(4)


def set_traj_accel_limits(accel: float, decel: float) -> bytes:
    return struct.pack("<ff", accel, decel)


def encoder_estimates(pos_turns: float, vel_turns_s: float) -> bytes:
    return struct.pack("<ff", pos_turns, vel_turns_s)


@dataclass(frozen=True)
class Heartbeat:
    axis_error: int
    axis_state: int
    motor_error: bool = False
    encoder_error: bool = False
    controller_error: bool = False
    trajectory_done: bool = False

    def encode(self) -> bytes:
        b7 = (1 if self.controller_error else 0) | (0x80 if self.trajectory_done else 0)
        return struct.pack(
            "<IBBBB", self.axis_error, self.axis_state, int(self.motor_error), int(self.encoder_error), b7
        )

    @classmethod
    def decode(cls, data: bytes) -> Heartbeat:
        err, state, m, e, b7 = struct.unpack("<IBBBB", bytes(data[:8]).ljust(8, b"\0"))
        return cls(err, state, bool(m & 1), bool(e & 1), bool(b7 & 1), bool(b7 & 0x80))


def decode_estimates(data: bytes) -> tuple[float, float]:
    pos, vel = struct.unpack("<ff", bytes(data[:8]))
    return pos, vel


def decode_input_pos(data: bytes) -> tuple[float, float, float]:
    pos, vff, tff = struct.unpack("<fhh", bytes(data[:8]))
    return pos, vff / 1000.0, tff / 1000.0
