"""The world, reached over Zenoh: the same narrow port the sim backends use in-process."""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from roomhear_svc.contracts.messages import NDArray
from roomhear_svc.transport import call, call_full, key
from sim.world import MoveOutcome, Rendered


class WorldClient:
    def __init__(self, session: Any, robot: str, timeout_s: float = 10.0) -> None:
        self.s = session
        self.robot = robot
        self.timeout_s = timeout_s
        self._fs: float | None = None
        self._arms: tuple[float, np.ndarray] | None = None

    def _call(self, verb: str, payload: dict[str, Any] | None = None) -> dict[str, Any]:
        body = json.dumps(payload or {}).encode()
        return json.loads(call(self.s, key(self.robot, "sim", verb), body, self.timeout_s))

    @property
    def fs_hz(self) -> float:
        if self._fs is None:
            self._fs = float(self._call("state")["fs_hz"])
        return self._fs

    def move(self, dx_m: float, dy_m: float, dtheta_rad: float) -> MoveOutcome:
        d = self._call("move", {"dx_m": dx_m, "dy_m": dy_m, "dtheta_rad": dtheta_rad})
        odo = np.asarray(d["odometry"])
        return MoveOutcome(float(d["travelled_m"]), bool(d["contact"]), np.full(3, np.nan), odo)

    def set_arms(self, rotation_rad: float, extensions_m: np.ndarray) -> bool:
        ext = [float(e) for e in extensions_m]
        d = self._call("set_arms", {"rotation_rad": rotation_rad, "extensions_m": ext})
        self._arms = (float(d["rotation_rad"]), np.asarray(d["extensions_m"], dtype=float))
        return bool(d["ok"])

    def arms_state(self, fresh: bool = True) -> tuple[float, np.ndarray]:
        if fresh or self._arms is None:
            d = self._call("state")
            self._arms = (float(d["rotation_rad"]), np.asarray(d["extensions_m"], dtype=float))
        return self._arms[0], self._arms[1].copy()

    @property
    def frame_id(self) -> str:
        return str(self._call("state")["frame_id"])

    def odometry_pose(self) -> np.ndarray:
        return np.asarray(self._call("state")["odometry"], dtype=float)

    def render_measurement(self, duration_s: float, sweeps: int = 1) -> Rendered:
        body = json.dumps({"duration_s": duration_s, "sweeps": sweeps}).encode()
        ans = call_full(self.s, key(self.robot, "sim", "render"), body, self.timeout_s)
        d = json.loads(ans.payload)
        return Rendered(
            NDArray.model_validate(d["rirs"]).array(ans.data),
            np.asarray(d["peak"], dtype=float),
            float(d["rotation_rad"]),
            np.asarray(d["extensions_m"], dtype=float),
            [[int(v) for v in k] for k in d["noise_keys"]],
        )

    def truth(self) -> dict[str, Any]:
        return self._call("truth")
