"""The paper's planner, as written: three stops per wall, moving parallel to it.

- Each stop reports one wall: the first-order image of the biggest cluster
  closest to the source (walls already confirmed are skipped).
- Stop 1 gives w1; the robot drives parallel to w1, towards the side farther
  from walls already established or examined; if stop 2 reports a wall
  approximately equal to w1 it drives on the same way to stop 3; a third match
  confirms the wall (the mean of the three views).
- No match: change the extension and measure again; still none: move randomly
  and start the search again.
- After a confirmation the next candidate of the current stop starts the next
  search. The room is complete when the confirmed walls close a polygon in
  which every wall meets two others (Theorem 1) and no wall heard so far cuts
  that polygon (the paper only met rectangles, where Theorem 1 suffices; in a
  pentagon three alternate walls already close a triangle). A confirmed line
  that bounds nothing is left out of that polygon (``drop_redundant``): in a
  convex room it can only be a higher-order image's bisector, and kept it
  would hold the room open for ever.
- Not the paper's: under closure ``evidence`` the closed polygon is a success
  only if the echoes heard show each corner reached by both its walls, and no
  wall is heard beyond it as a wall is confirmed (a T's stem, through its bar's
  wall); under ``walls`` also every wall heard along its edge. The
  paper's search looks for walls, never for corners or stretches, so what is not
  shown yet is verified as any planner's would be (``verify``): the robot drives
  in front of it and listens there, ``VERIFY_TRIES`` times each, nearest first;
  these stops are counted apart (``verification_stops``). A corner or stretch
  still not shown ends the mission ``success: false`` naming what is
  open (an L room closes as its bounding rectangle under Theorem 1).
  ``closure = "paper"`` keeps the rule as written, for the reproduction.
"""

from __future__ import annotations

import math

import numpy as np

from roomhear_svc.config import MissionConfig
from roomhear_svc.estimation.stop import StopParams, first_order_candidates
from roomhear_svc.estimation.walls import (
    Polygon,
    Wall,
    approx_equal,
    mean_wall,
    room_polygon,
    to_local,
)
from roomhear_svc.planning.base import (
    Action,
    ConfirmedWall,
    Finish,
    Heard,
    MapState,
    Move,
    MoveResult,
    Observation,
    Scan,
    ScanResult,
    hear,
    reach,
    stop_images,
)
from roomhear_svc.planning.base import clearance as clearance_of
from roomhear_svc.planning.corners import (
    beyond_reason,
    corners_unreached,
    not_closed_reason,
    unheard_reason,
    unheard_stretches,
    unreached_reason,
    walls_beyond,
)
from roomhear_svc.planning.verify import WALL_GAP_M, CornerKey, Goal, next_goal, step_toward


class PaperPlanner:
    name = "paper"

    def __init__(self, cfg: MissionConfig) -> None:
        self.cfg = cfg
        self.map = MapState()
        self.rng = np.random.default_rng(np.random.SeedSequence([cfg.seed & 0xFFFFFFFF, 0x7061]))
        self.prm = StopParams(c_m_s=cfg.c_m_s, **cfg.stop_params)
        self.pose = np.zeros(3)
        self.ext_idx = 0
        self.tries_here = 0
        self.new_stop = True
        self.stop_no = 0
        self.since_progress = 0
        self.chain: list[tuple[int, Wall]] = []  # the views of the wall being pursued
        self.direction: np.ndarray | None = None
        self.obstacles: list[Wall] = []  # candidate walls of the current stop, kept clear of
        self.heard: list[Heard] = self.map.echoes  # every first-order echo heard (start frame), for the corner evidence
        self.places: list[np.ndarray] = self.map.places  # where each stop's images were heard from ...
        self.images: list[np.ndarray] = self.map.images  # ... and its images (start frame), for the corners' own echoes
        self.loud: list[np.ndarray] = []  # ... its strong ones (``walls_beyond``)
        self.verifying = False  # Theorem 1 closed the room with corners the echoes do not show yet
        self.goal: Goal | None = None  # ... the one being gone to (a corner, or a stretch to hear)
        self.goal_tries: dict[CornerKey, int] = {}  # ... arrivals in front of each

    # --- protocol ---------------------------------------------------------------------
    def start(self) -> Action:
        return self._scan()

    def observe(self, obs: Observation) -> Action:
        if isinstance(obs, MoveResult):
            self.pose = obs.pose
            if self.goal is not None and not obs.contact and self.map.polygon is not None:
                step = step_toward(self.pose, self.goal.point, self.map.polygon, self.cfg)
                if step is not None:  # on the way to a corner or a stretch: no stop until there
                    return step
            self.new_stop = True
            if self.stop_no >= self.cfg.max_stops:
                budget = f"step budget: {self.cfg.max_stops} stops without closing the room"
                return self._finish(False, f"{budget}; {self._left_open()}")
            if self.since_progress >= self.cfg.no_progress_stops:
                stuck = f"no progress: no new wall in {self.since_progress} stops"
                return self._finish(False, f"{stuck}; {self._left_open()}")
            return self._scan()
        assert isinstance(obs, ScanResult)
        self.pose = obs.pose
        if self.new_stop:
            self.stop_no += 1
            self.since_progress += 1
            self.map.stops.append(obs.pose.copy())
            self.map.verification_stops += self.verifying
            self.new_stop = False
            self.tries_here = 1
        else:
            self.tries_here += 1
        cands = self._candidates(obs)
        if self.verifying and self.map.polygon is not None and not self.map.open_candidates(*self._tols()):
            return self._closed(self.map.polygon)
        self.verifying, self.goal = False, None  # a wall heard cutting the polygon: the search goes on
        if not self.chain:
            return self._begin(cands)
        reported = cands[0] if cands else None
        if reported is not None and all(approx_equal(reported, w, *self._tols()) for _, w in self.chain):
            self.chain.append((self.stop_no, reported))
            if len(self.chain) < 3:
                return self._along(self.direction)
            self._confirm()
            if self.map.polygon is not None and not self.map.open_candidates(*self._tols()):
                return self._closed(self.map.polygon)
            rest = [w for w in cands[1:] if not self._is_confirmed(w)]
            return self._begin(rest)
        if self.tries_here < len(self.cfg.extensions_m):
            self.ext_idx = (self.ext_idx + 1) % len(self.cfg.extensions_m)
            return self._scan()
        self.chain = []
        self.ext_idx = 0
        return self._random_move()

    # --- helpers ----------------------------------------------------------------------
    def _tols(self) -> tuple[float, float]:
        return math.radians(self.cfg.angle_tol_deg), self.cfg.offset_tol_m

    def _left_open(self) -> str:
        """What a mission cut short leaves open, with what it confirmed."""
        n = len(self.map.confirmed)
        poly = self.map.polygon
        if poly is None:
            return f"{n} walls confirmed, whose lines close no polygon"
        open_corners = corners_unreached(poly, self.heard, self.places, self.images)
        return f"{unreached_reason(open_corners)}; {n} walls confirmed" if open_corners else f"{n} walls confirmed"

    def _finish(self, ok: bool, why: str) -> Finish:
        return Finish(ok, why)

    def _closed(self, poly: Polygon) -> Action:
        """Theorem 1 closed the polygon. The paper calls that a success; in a room that is not convex it
        may be the bounding box of an L, so the evidence must also show every corner reached by both its
        walls (``corners_unreached``), under closure ``walls`` every wall heard along its edge
        (``unheard_stretches``), and no wall be heard beyond it as a wall is confirmed (``walls_beyond``),
        or the mission ends unresolved, naming what is open. For corners and stretches, the robot first
        listens in front of each (``verify.next_goal``) until its tries are spent."""
        closed = "room closed: every wall meets two others (Theorem 1)"
        if self.cfg.closure == "paper":
            return self._finish(True, closed)
        open_corners = corners_unreached(poly, self.heard, self.places, self.images)
        stretches = self._unheard(poly)
        beyond = walls_beyond(poly, self.heard, self.places, self.loud)
        if not open_corners and not stretches and not beyond:
            heard = ", every corner heard reached by both its walls"
            along = f", every wall heard along its edge (no stretch over {WALL_GAP_M:g} m unheard)"
            return self._finish(True, closed + heard + (along if self.cfg.closure == "walls" else ""))
        if not beyond:
            goal = next_goal(poly, open_corners, stretches, self.goal_tries, self.pose[:2], clearance_of(self.cfg))
            if goal is not None:
                self.verifying, self.goal = True, goal
                self.goal_tries[goal.key] = self.goal_tries.get(goal.key, 0) + 1
                step = step_toward(self.pose, goal.point, poly, self.cfg)
                return step if step is not None else self._scan()
        reasons = (
            unreached_reason(open_corners) if open_corners else "",
            unheard_reason(poly, stretches, WALL_GAP_M) if stretches else "",
            beyond_reason(beyond),
        )
        n = len(self.map.confirmed)
        why = "; ".join(r for r in reasons if r)
        return self._finish(False, not_closed_reason(why, poly, self.heard, self.places, self.images, n))

    def _unheard(self, poly: Polygon) -> list[tuple[int, float, float]]:
        """Closure ``walls``: the stretches of the polygon's edges no echo was heard reflecting from."""
        if self.cfg.closure != "walls":
            return []
        return unheard_stretches(poly, self.heard, self.places, self.images, WALL_GAP_M, max(self.cfg.extensions_m))

    def _scan(self) -> Scan:
        step = math.radians(self.cfg.rotation_step_deg)
        return Scan(self.cfg.extensions_m[self.ext_idx], tuple(k * step for k in range(self.cfg.rotations)))

    def _is_confirmed(self, w: Wall) -> bool:
        return any(approx_equal(w, c.wall, *self._tols()) for c in self.map.confirmed)

    def _candidates(self, obs: ScanResult) -> list[Wall]:
        """The stop's first-order candidates in the start frame, confirmed walls left out."""
        known = [to_local(w, obs.pose) for w in self.map.walls()]
        fo = first_order_candidates(obs.analysis, self.prm, known)
        heard = hear(self.stop_no, obs.pose, obs.analysis, fo)
        self.heard += heard  # every echo, confirmed walls' too: where each wall was heard reaching
        self.places.append(obs.pose[:2].copy())
        self.images.append(stop_images(obs.pose, obs.analysis))
        self.loud.append(stop_images(obs.pose, obs.analysis, self.prm))
        self.map.clusters += [(h.stop, h.image, h.support) for h in heard]
        self.obstacles = [h.wall for h in heard]
        fresh = []
        for h in heard:
            if not self._is_confirmed(h.wall):
                fresh.append(h.wall)
                self.map.examined.append(h)
        return fresh

    def _confirm(self) -> None:
        views = [w for _, w in self.chain]
        self.map.confirmed.append(ConfirmedWall(mean_wall(views), list(self.chain)))
        self.map.polygon = room_polygon(self.map.walls(), drop_redundant=True)
        self.chain = []
        self.since_progress = 0

    def _begin(self, cands: list[Wall]) -> Action:
        """Start pursuing the first candidate: drive parallel to it, exploring."""
        if not cands:
            return self._random_move()
        w1 = cands[0]
        self.chain = [(self.stop_no, w1)]
        tangent = np.array([-w1.normal[1], w1.normal[0]])
        known = self.map.walls() + [h.wall for h in self.map.examined]
        here = self.pose[:2]

        def openness(d: np.ndarray) -> float:
            dest = here + d * self.cfg.step_m
            return min((abs(float(w.signed_distance(dest)[0])) for w in known if w is not w1), default=math.inf)

        first, second = sorted((tangent, -tangent), key=openness, reverse=True)
        for d in (first, second):
            if self._reach(d) >= 0.1:
                self.direction = d
                return self._along(d)
        self.chain = []
        return self._random_move()

    def _reach(self, d: np.ndarray) -> float:
        """How far the robot may go along ``d`` without nearing a known or candidate wall."""
        return reach(self.pose, d, self.map.walls() + self.obstacles, self.cfg)

    def _along(self, d: np.ndarray | None) -> Action:
        assert d is not None
        s = self._reach(d)
        if s < 0.05:
            d = -d
            self.direction = d
            s = self._reach(d)
            if s < 0.05:
                self.chain = []
                return self._random_move()
        return Move(float(d[0] * s), float(d[1] * s))

    def _random_move(self) -> Action:
        for _ in range(32):
            a = self.rng.uniform(0, 2 * math.pi)
            d = np.array([math.cos(a), math.sin(a)])
            s = self._reach(d)
            if s >= 0.2:
                return Move(float(d[0] * s), float(d[1] * s))
        a = self.rng.uniform(0, 2 * math.pi)
        return Move(0.1 * math.cos(a), 0.1 * math.sin(a))
