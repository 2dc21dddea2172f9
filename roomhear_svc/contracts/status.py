"""A mission's status: one enum, owned here, that the planner service, the map store and clients share.

Planners do not write it: they return ``Finish``; the service sets the status from what happened
(the mission's end, a fault, a pause, a restart). Members are strings, so JSON carries them as such.
"""

from __future__ import annotations

from enum import StrEnum


class MissionStatus(StrEnum):
    RUNNING = "running"
    PAUSED = "paused"  # an emergency stop or a driver fault holds it; it goes on when re-armed
    INTERRUPTED = "interrupted"  # the planner stopped cleanly mid-mission; it resumes when started again
    SUCCESS = "success"
    FAILED = "failed"
    ABANDONED = "abandoned"  # unfinished, and not resumable here: another world, rig or odometry frame

    @classmethod
    def ended(cls, success: bool) -> MissionStatus:
        return cls.SUCCESS if success else cls.FAILED

    @property
    def resumable(self) -> bool:
        """A mission whose planner stopped before it ended."""
        return self in RESUMABLE


RESUMABLE = frozenset({MissionStatus.RUNNING, MissionStatus.PAUSED, MissionStatus.INTERRUPTED})


CANCELLED_REASON = "cancelled"


class MissionCancelled(Exception):
    """A mission ended on request (``planner/cancel``, Ctrl-C): its result says ``cancelled``.

    Raised where the mission waits (a driver call, a pause) so that a cancel is not held up by a
    measurement or an emergency stop; the mission loop turns it into its end, the map kept."""
