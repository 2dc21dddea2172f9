"""Zenoh client proxies of the driver services: the same Protocols as the backends.

With a ``DriverWatch`` they pause through a driver's death or an emergency stop
and repeat the command that was cut (see ``roomhear_svc.watch``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import zenoh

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
    OdometryFrame,
    Pose2D,
    finish_move,
)
from roomhear_svc.transport import call_full, call_model, key
from roomhear_svc.watch import DriverWatch


class _Proxy:
    service = ""

    def __init__(self, session: Any, robot: str, timeout_s: float = 30.0, watch: DriverWatch | None = None) -> None:
        self.s, self.robot, self.timeout_s, self.watch = session, robot, timeout_s, watch

    def _k(self, verb: str) -> str:
        return key(self.robot, self.service, verb)

    def _model(self, verb: str, req: Any, reply: type[Any], tok: zenoh.CancellationToken | None = None) -> Any:
        return call_model(self.s, self._k(verb), req, reply, self.timeout_s, tok)

    def _call(self, verb: str, req: Any, reply: type[Any]) -> Any:
        if self.watch is None:
            return self._model(verb, req, reply)
        return self.watch.call(self.service, lambda tok: self._model(verb, req, reply, tok))


class BaseProxy(_Proxy):
    service = "base"
    _last: Pose2D | None = None

    def move(self, cmd: BaseMove) -> BaseMoveResult:
        if self.watch is None:
            return self._model("move", cmd, BaseMoveResult)
        start = self._last or self.pose()
        attempts = 0

        def go(tok: zenoh.CancellationToken) -> BaseMoveResult:
            nonlocal attempts
            attempts += 1
            if attempts == 1:
                return self._model("move", cmd, BaseMoveResult, tok)
            now = self._model("pose", Empty(), Pose2D, tok)  # a cut move: drive what is left of it
            return finish_move(lambda rest: self._model("move", rest, BaseMoveResult, tok), start, cmd, now)

        out = self.watch.call(self.service, go)
        self._last = out.odometry
        return out

    def pose(self) -> Pose2D:
        self._last = self._call("pose", Empty(), Pose2D)
        return self._last

    def odometry_frame(self) -> str:
        return str(self._call("frame", Empty(), OdometryFrame).frame_id)

    def stop(self) -> None:
        self._call("stop", Empty(), Ack)


class ArmsProxy(_Proxy):
    service = "arms"

    def set(self, cmd: ArmsSet) -> ArmsState:
        return self._call("set", cmd, ArmsState)

    def state(self) -> ArmsState:
        return self._call("get", Empty(), ArmsState)

    def stop(self) -> None:
        self._call("stop", Empty(), Ack)


class AudioProxy(_Proxy):
    service = "audio"

    lease: str | None = None  # the planner's: its missions' sweeps are never interleaved with another client's

    def measure(self, req: MeasureRequest, started: Callable[[], None] | None = None) -> Measurement:
        if self.lease is not None:
            req = req.model_copy(update={"lease": self.lease})
        body = req.model_dump_json().encode()

        def go(tok: zenoh.CancellationToken | None) -> Measurement:
            ans = call_full(self.s, self._k("measure"), body, self.timeout_s, tok, sent=started)
            return MeasurementWire.decode(ans.payload, ans.data)

        return go(None) if self.watch is None else self.watch.call(self.service, go)
