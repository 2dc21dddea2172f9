"""Planners: where the robot goes next and what it measures, from what it has heard so far."""

from roomhear_svc.planning.base import Finish, Move, Planner, Scan
from roomhear_svc.registry import make_planner

__all__ = ["Finish", "Move", "Planner", "Scan", "make_planner"]
