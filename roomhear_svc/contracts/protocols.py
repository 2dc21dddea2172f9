"""Driver Protocols: what the planner needs from a base, the arms and the audio device.

A backend (simulated, CAN, sounddevice) or a Zenoh proxy of a driver service
implements them; the planner cannot tell which.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

from roomhear_svc.contracts.messages import (
    ArmsSet,
    ArmsState,
    BaseMove,
    BaseMoveResult,
    Measurement,
    MeasureRequest,
    Pose2D,
)


@runtime_checkable
class Base(Protocol):
    def move(self, cmd: BaseMove) -> BaseMoveResult: ...
    def pose(self) -> Pose2D: ...
    def stop(self) -> None: ...
    def odometry_frame(self) -> str:
        """The name of the frame ``pose`` is in; a new name when the odometry restarted."""
        ...


@runtime_checkable
class Arms(Protocol):
    def set(self, cmd: ArmsSet) -> ArmsState: ...
    def state(self) -> ArmsState: ...
    def stop(self) -> None: ...


@runtime_checkable
class Audio(Protocol):
    def measure(self, req: MeasureRequest, started: Callable[[], None] | None = None) -> Measurement:
        """Emit, record, deconvolve. ``started`` is called once the measurement is under way
        (the sweep playing; over Zenoh, the request sent): the caller may use the wait."""
        ...
