"""Zenoh client proxies of the driver services: the same Protocols as the backends."""

from __future__ import annotations

from typing import Any

from roomhear_svc.contracts.messages import (
    Ack,
    ArmsSet,
    ArmsState,
    BaseMove,
    BaseMoveResult,
    Empty,
    Measurement,
    MeasurementWire,
    MeasureRequest,
    Pose2D,
)
from roomhear_svc.transport import call_full, call_model, key


class _Proxy:
    service = ""

    def __init__(self, session: Any, robot: str, timeout_s: float = 30.0) -> None:
        self.s, self.robot, self.timeout_s = session, robot, timeout_s

    def _k(self, verb: str) -> str:
        return key(self.robot, self.service, verb)


class BaseProxy(_Proxy):
    service = "base"

    def move(self, cmd: BaseMove) -> BaseMoveResult:
        return call_model(self.s, self._k("move"), cmd, BaseMoveResult, self.timeout_s)

    def pose(self) -> Pose2D:
        return call_model(self.s, self._k("pose"), Empty(), Pose2D, self.timeout_s)

    def stop(self) -> None:
        call_model(self.s, self._k("stop"), Empty(), Ack, self.timeout_s)


class ArmsProxy(_Proxy):
    service = "arms"

    def set(self, cmd: ArmsSet) -> ArmsState:
        return call_model(self.s, self._k("set"), cmd, ArmsState, self.timeout_s)

    def state(self) -> ArmsState:
        return call_model(self.s, self._k("get"), Empty(), ArmsState, self.timeout_s)

    def stop(self) -> None:
        call_model(self.s, self._k("stop"), Empty(), Ack, self.timeout_s)


class AudioProxy(_Proxy):
    service = "audio"

    def measure(self, req: MeasureRequest) -> Measurement:
        ans = call_full(self.s, self._k("measure"), req.model_dump_json().encode(), self.timeout_s)
        return MeasurementWire.decode(ans.payload, ans.attachment)
