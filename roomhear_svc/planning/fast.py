"""Planner ``fast`` (ours): every cluster of every stop, walls confirmed by consistency across stops.

- Each stop reports *all* its first-order candidates (the reflective-point
  consistency rule of the engine: an image whose wall would lie behind an
  accepted nearer wall is of higher order), not only the nearest.
- Candidates of all stops are tracked in the start frame; a wall is accepted
  once three stops at distinct places saw it ("approximately equal" views),
  so it is never less safe than ``paper``.
- The arms turn only until the clusters are stable: batches of three
  orientations (the cross repeats itself every 90 degrees), stopping when a
  new batch changes no candidate.
- Where two candidate walls meet near the robot (first- and second-order
  echoes crowd), the next scan uses a shorter extension.
- The next stop is chosen for what it will confirm: a full step towards the
  middle of the walls heard so far (away from corners), kept clear of them;
  a candidate heard once is followed along its own strip (a short wall is
  heard only from in front of it).
- A closed polygon is not yet the room: every corner must be shown not to hide
  a short wall (``planning.corners``), by a stop in front of it or by its
  corner image; the robot goes to listen where that is not yet shown.
- Where that polygon fails and the evidence says the room is not convex (sound
  heard through its walls, a contact inside it), the map becomes the floor plan
  of segments (``planning.floorplan``) and the robot explores for it.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from roomhear_svc.config import MissionConfig
from roomhear_svc.estimation.floorplan import (
    Segment,
    Stretch,
    chained_walls,
    close_floor_plan,
    echo_paths,
    free_ends,
    openings,
    reflex_corners,
    segments_of,
    stretches_of,
)
from roomhear_svc.estimation.stop import ConfigCandidates, StopParams, analyse, first_order_candidates
from roomhear_svc.estimation.walls import (
    Polygon,
    Wall,
    angle_diff,
    approx_equal,
    mean_wall,
    room_polygon,
    to_local,
    transform,
)
from roomhear_svc.geometry import rotate, rotation
from roomhear_svc.planning.base import (
    Action,
    ConfirmedWall,
    Finish,
    MapState,
    Move,
    MoveResult,
    Observation,
    Scan,
    ScanResult,
    clearance,
    hear,
    reach,
    stop_images,
)
from roomhear_svc.planning.corners import (
    Chamfers,
    beyond_reason,
    chain_bounces,
    corner_echo_places,
    corners_unreached,
    echo_crosses,
    heard_through,
    in_front_of,
    independent_places,
    listening_point,
    not_closed_reason,
    possible_chamfers,
    unheard_reason,
    unheard_stretches,
    unreached_reason,
    wall_reach,
    walls_beyond,
)
from roomhear_svc.planning.floorplan import (
    clear_run,
    confirmed_echoes,
    edge_distance,
    inside_clear,
    is_reflex,
    opening_crossings,
    reflex_listening_points,
    route,
)
from roomhear_svc.planning.reflectors import heard_stretch, in_front, surface_distance, walls_behind
from roomhear_svc.planning.verify import WALL_GAP_M, corner_key, inward_normal, stretch_middle

BATCH_DEG = (0.0, 30.0, 60.0)  # one batch: three distinct orientations of the cross
CROSS_PERIOD_DEG = 90.0  # four arms at right angles: the turret turned by this puts microphones where others were
TURRET_SPAN_DEG = 270.0  # orientations are asked within this of zero, well inside the arms' contract
MIN_WALL_M = 1.0  # the shortest wall a corner is checked for
CORNER_TRIES = 3  # stops spent on one corner before its check is given up (and said so)
MAX_CHAINED = 2  # chain images left out of a floor plan at once (the bottom's and the top's, past a room's ends)
CHAIN_INSIDE_M = 0.1  # a wall at a chain image heard this far inside the plan without it is no chain's
CONTACT_SLACK_M = 0.1  # a contact this much beyond the robot's clearance from every wall is something unmapped
REACH_TRIES = 2  # stops spent listening in front of a corner for its walls before it is left open
ACROSS_STEP_M, ACROSS_WAYS = 0.4, 16  # a step to hear a corner's echo again across its walls, the ways tried
SHALLOW_DEG = 5.0  # neighbouring walls turning by less are not told from one wall confirmed twice
ARRIVED_M = 0.1  # a goal this near is reached
GAP_TRIES = 2  # stops spent listening in front of an unheard stretch before it is left open (and said)
GAP_GRID_M = 0.25  # the grid of places weighed for hearing unheard stretches (on the convex polygon)
AHEAD_STOPS = 3  # ... and the stops, from the start, that go there before the walls are confirmed
BEYOND_LINE_M = 0.1  # a stop this far outside a wall's line: the line does not bound the room
END_BACK_M = 0.35  # in front of a free end, this far back along its part: a wall turning there is heard clear
TIGHT_STEP_M = 0.22  # along a wall heard from a tight place: just over what makes views independent
BACK_OFF_M = 0.4  # back from a contact made on the way to a listening point, before listening
TRANSIT_DRIFT_M = 0.05  # on the way to one, listen before the odometry may have drifted more than this
TRANSIT_DETOUR = 2.0  # ... or before the way driven since the last stop is this many times as long as the
TRANSIT_SLACK_M = 1.0  # straight way from there to the point, and this much more (a way round walls is)
FOLLOW_TRIES = 4  # stops listening along a candidate that cuts the room, not hearing it, before it is a stray
# in noise a far wall's image is found by far fewer orientations than a near one's: there a cluster
# counts from a quarter of the best one's support (still three configurations, StopParams.min_support);
# in clean rooms half, the engine's default (a quarter cost polygon rooms: 7 of 200 made no progress)
NOISY_SUPPORT_FRAC = 0.25
MATCH_ANGLE_DEG, MATCH_OFFSET_M = 5.0, 0.1  # a view close enough to a tracked wall to localise on it
MAX_DRIFT_DEG, MAX_DRIFT_M = 3.0, 0.1  # a larger correction at one stop is a wrong match, not drift
MIN_DRIFT_DEG, MIN_DRIFT_M = 0.03, 0.002  # a smaller one is the views' own scatter, not drift
AGREE_DEG, AGREE_M = 0.2, 0.005  # walls that localise the robot together must agree on it this well
FIX_CROSS_DEG = 10.0  # walls whose lines cross at less than this fix the position only across them
TRUSTED_VIEWS = 3  # a wall heard from this many places may localise the robot alone
STUCK_STOPS = 5  # stops without a new wall, in a room still open, before the robot goes back to a young wall
YOUNG_RECENT_STOPS = 10  # ... heard within this many stops (an older one is more likely a stray)
YOUNG_LISTEN_M = 2.0  # ... listened to from at most this far (its echo then comes back from 4 m)
DRIFT_SIGMAS = 3.0  # a young wall alone may correct the pose by up to this many sigmas of odometry drift


Goal = tuple[tuple[int, int], np.ndarray, float]  # a corner's key, where to listen for it, how far it was


def approaching(goal: Goal, todo: Collection[tuple[int, int]], here: np.ndarray) -> Goal | None:
    """The goal kept, nearer now, while its corner is still to do and the robot is getting there;
    None once it has arrived or stopped getting nearer (the caller counts a try)."""
    key, point, before = goal
    dist = float(np.linalg.norm(point - here))
    return (key, point, dist) if key in todo and dist > ARRIVED_M and dist < before - 0.05 else None


def next_try(
    goal: Goal | None, tries: dict[tuple[int, int], int], todo: dict, here: np.ndarray, limit: int
) -> Goal | None:
    """The goal kept while the robot gets nearer to it (``approaching``); else, if there was one, a try
    counted on its key, the key taken out of ``todo`` once it has ``limit`` of them, and None."""
    if goal is None:
        return None
    nearer = approaching(goal, todo, here)
    if nearer is not None:
        return nearer
    key = goal[0]
    tries[key] = tries.get(key, 0) + 1  # arrived, or no nearer: a try
    if tries[key] >= limit:
        todo.pop(key, None)
    return None


def turret_path(angles_deg: list[float], at_deg: float) -> list[float]:
    """``angles_deg`` in the order, and each at the equivalent angle, that turns the turret least from
    ``at_deg``: the cross repeats every 90 degrees, so a batch may start wherever the last one ended."""
    asc = sorted(angles_deg)
    best: tuple[float, list[float]] | None = None
    for order in (asc, asc[::-1]):
        for k in range(-4, 5):
            path = [a + k * CROSS_PERIOD_DEG for a in order]
            if max(abs(a) for a in path) > TURRET_SPAN_DEG:
                continue
            cost = abs(path[0] - at_deg) + sum(abs(b - a) for a, b in itertools.pairwise(path))
            if best is None or cost < best[0] - 1e-9:
                best = (cost, path)
    assert best is not None  # k = 0 keeps angles in [0, 180) inside the span
    return best[1]


class Match(NamedTuple):
    """A wall of this stop (robot frame) matched to a tracked wall: what relocalisation aligns on."""

    local: Wall
    track: Wall
    views: int  # the track's views: its weight
    places: int  # the distinct places it was heard from
    since_m: float  # path driven since its last view: how far the odometry may have drifted from it


@dataclass
class Track:
    views: list[tuple[int, Wall]] = field(default_factory=list)
    places: list[np.ndarray] = field(default_factory=list)  # where each view was heard from
    driven_m: list[float] = field(default_factory=list)  # the path length at each view
    misses: int = 0  # stops sent to hear it again that did not (reset by a new view)
    reflector: bool = False  # a wall was heard behind it, parallel (``planning.reflectors``): not the room's
    nearest_m: float = math.inf  # how near the robot has got to the point it is sent to hear it from

    @property
    def wall(self) -> Wall:
        return mean_wall([w for _, w in self.views], by_support=True)

    @property
    def stops(self) -> set[int]:
        return {s for s, _ in self.views}

    def strip_step(self, nearer_m: float = 0.0) -> np.ndarray:
        """Where to hear it from next: beside where it was last heard (``nearer_m`` closer to it), along it,
        alternately either way and farther each time (a short wall is heard only from in front of it)."""
        w = self.wall
        tangent = np.array([-w.normal[1], w.normal[0]])
        k = len(self.places) + self.misses
        sign = 1.0 if k % 2 else -1.0
        return self.places[-1] + nearer_m * w.normal + sign * 0.3 * k * tangent

    @property
    def stray(self) -> bool:
        """Listened for at ``FOLLOW_TRIES`` stops sent beside where it was heard, and never heard again.

        A wall reflects the robot's sound at the point halfway to its image; a step of 0.3 m along
        the wall moves that point by 0.15 m, so a real wall heard once is heard again from beside
        that place. An echo that is not is of a higher order or of the noise: not a wall.
        """
        return self.misses >= FOLLOW_TRIES

    def independent(self, apart_m: float = 0.2) -> int:
        """Views from places at least ``apart_m`` apart (a revisited place adds nothing)."""
        return independent_places(self.places, apart_m)


class FastPlanner:
    name = "fast"

    def __init__(self, cfg: MissionConfig) -> None:
        self.cfg = cfg
        self.map = MapState()
        self.rng = np.random.default_rng(np.random.SeedSequence([cfg.seed & 0xFFFFFFFF, 0x6661]))
        self.prm = StopParams(c_m_s=cfg.c_m_s, **cfg.stop_params)
        self.noisy_prm = StopParams(c_m_s=cfg.c_m_s, support_frac=NOISY_SUPPORT_FRAC, **cfg.stop_params)
        self.pose = np.zeros(3)  # in the map frame: the odometry corrected by ``fix``
        self.fix = np.zeros(3)  # rigid map-from-odometry transform (dx, dy, dtheta): the drift the walls showed
        self.driven_m = 0.0  # path length so far (odometry)
        self.listened_m = 0.0  # ... at the last stop
        self.stop_no = 0
        self.new_stop = True
        self.verifying = False  # the next stop is one the closure rule asked for (counted apart)
        self.batches = 0
        self.turret_deg = 0.0  # the last orientation asked for: where the next batch starts from
        self.configs: list[ConfigCandidates] = []
        self.last: list[np.ndarray] = []
        self.tracks: list[Track] = []
        self.extension = max(cfg.extensions_m)
        self.since_progress = 0
        self.places: list[np.ndarray] = self.map.places  # where each stop listened (start frame)
        self.images: list[np.ndarray] = self.map.images  # every cluster each stop heard (start frame)
        self.map.echoes = self.map.examined  # every echo heard is examined: the closure's evidence
        self.loud: list[np.ndarray] = []  # ... its strong ones (``walls_beyond``)
        self.visited: list[np.ndarray] = [np.zeros(2)]
        self.goal: np.ndarray | None = None
        self.corner_tries: dict[tuple[int, int], int] = {}
        self.corner_goal: Goal | None = None
        self.unchecked: list[tuple[int, int]] = []
        self.following: tuple[Track, np.ndarray] | None = None  # the candidate the last move went to hear, where
        self.contacts: list[np.ndarray] = []  # where a move stopped at contact (map frame)
        self.reach_tries: dict[tuple[int, int], int] = {}
        self.reach_goal: Goal | None = None
        self.gap_tries: dict[tuple[int, int], int] = {}  # closure 'walls': stops spent on each unheard stretch
        self.gap_goal: Goal | None = None
        self.unheard_memo: tuple[Polygon, tuple[int, int], list[tuple[int, float, float]]] | None = None
        self.across_goal: np.ndarray | None = None  # a step across a corner's walls, to hear its echo again
        self.across_done: set[tuple[int, int]] = set()  # ... the corners it was taken for
        self.ahead_goal: np.ndarray | None = None  # closure 'walls', walls not yet confirmed: where to hear them
        self.transit: tuple[np.ndarray, list[Wall]] | None = None  # a listening point driven to, its obstacles
        self.transits = True  # until one ran into something: the map then lacks a wall, listen at every step
        self.backing = False  # the move under way backs off from a contact made in transit
        # the floor plan of segments (``planning.floorplan``): entered only where the convex polygon failed
        self.plan = False
        self.through = np.zeros((0, 2))  # where sound went through a wall's line (map frame)
        self.heard_open = np.zeros((0, 2))  # ... as ``heard_through`` found it on a polygon that failed
        self.parts: list[list[Segment]] = []  # per confirmed wall, its heard parts (oriented segments)
        self.stands: list[list[Stretch]] = []  # ... as stretches: where it stands
        self.survey_goal: tuple[np.ndarray, float] | None = None  # a known wall's part listened for, how far
        self.survey_tries = 0
        self.surveyed: list[np.ndarray] = []  # ... given up: no nearer after CORNER_TRIES stops
        self.blocked: list[tuple[np.ndarray, np.ndarray]] = []  # where a move ran into something, and its way
        self.heading_for: np.ndarray | None = None  # the way of the move under way (map frame, unit)
        self.opening_goal: np.ndarray | None = None
        # an opening being crossed: its middle, in front of it, beyond it, going beyond yet, tries, nearest yet
        self.crossing: tuple[np.ndarray, np.ndarray, np.ndarray, bool, int, float] | None = None
        self.crossed: list[np.ndarray] = []  # the openings' middles gone through (or given up)
        self.tight = False  # the listening point under way is nearer a wall than the arms reach out: drawn in
        self.join_goal: tuple[np.ndarray, float, int] | None = None  # at a free end: where, how near yet, tries
        self.joined: list[np.ndarray] = []  # ... listened at, or given up
        self.tight_places: list[np.ndarray] = []  # where the robot listened so, arms drawn in

    def _tols(self) -> tuple[float, float]:
        return math.radians(self.cfg.angle_tol_deg), self.cfg.offset_tol_m

    def _scan(self) -> Scan:
        offset = (self.batches * 15.0) % 90.0 if self.batches < 2 else (self.batches * 7.0) % 90.0
        path = turret_path([d + offset for d in BATCH_DEG], self.turret_deg)
        self.turret_deg = path[-1]
        return Scan(self.extension, tuple(math.radians(d) for d in path))

    def start(self) -> Action:
        return self._scan()

    def observe(self, obs: Observation) -> Action:
        if isinstance(obs, MoveResult):
            self.driven_m += obs.travelled_m
            self.pose = self._corrected(obs.pose)
            self.visited.append(self.pose[:2].copy())
            if obs.contact:
                self.contacts.append(self.pose[:2].copy())
                if self.heading_for is not None:
                    self.blocked.append((self.pose[:2].copy(), self.heading_for))
                if self.transit is not None and not self.backing:
                    return self._back_off()
            self.backing = False
            step = self._step_to(*self.transit) if self.transit is not None else None
            if step is not None:
                return step
            self.transit = None
            self.new_stop = True
            return self._scan()
        assert isinstance(obs, ScanResult)
        self.pose = self._corrected(obs.pose)
        if self.new_stop:
            self.stop_no += 1
            self.listened_m = self.driven_m
            self.since_progress += 1
            self.map.stops.append(self.pose.copy())
            self.map.verification_stops += self.verifying
            self.new_stop, self.batches, self.configs, self.last = False, 0, [], []
        self.batches += 1
        self.configs.extend(obs.analysis.configs)
        prm = self.noisy_prm if obs.averaged else self.prm
        stop = analyse(self.configs, prm)
        known = [to_local(w, self.pose) for w in self.map.walls()]
        where = [[st.seen_from(self.pose) for st in sts] for sts in self.stands] if self.plan else None
        fo = first_order_candidates(stop, prm, known, where)
        positions = [cl.position for cl, _ in fo]
        # settled: no candidate moved by more than 2 mm, or than its own scatter where noise makes it wider
        stable = (
            self.batches >= 2
            and len(positions) == len(self.last)
            and all(
                min((np.linalg.norm(cl.position - q) for q in self.last), default=np.inf) < max(2e-3, cl.spread_m)
                for cl, _ in fo
            )
        )
        self.last = positions
        if not stable and self.batches * len(BATCH_DEG) < self.cfg.rotations:
            return self._scan()
        return self._after_stop(obs, stop, fo)

    def _after_stop(self, obs: ScanResult, stop: object, fo: list) -> Action:
        self._relocalise(obs.pose, fo)
        heard = hear(self.stop_no, self.pose, stop, fo)  # type: ignore[arg-type]
        self.places.append(self.pose[:2].copy())
        self.images.append(stop_images(self.pose, stop))  # type: ignore[arg-type]
        self.loud.append(stop_images(self.pose, stop, self.noisy_prm if obs.averaged else self.prm))  # type: ignore[arg-type]
        self.map.clusters += [(h.stop, h.image, h.support) for h in heard]
        self.map.examined += heard
        walls = [h.wall for h in heard]
        for w in walls:
            self._add_view(w)
        before = len(self.map.confirmed)
        self._confirm()
        if self._reflectors():
            self._confirm()
        self._count_miss()
        if len(self.map.confirmed) > before:
            self.since_progress = 0
        self._resume_transits()
        self.goal = self.ahead_goal = None
        if self.tight:
            self.tight_places.append(self.pose[:2].copy())
        self.tight = False
        self.verifying = False
        if self.map.polygon is not None and not self.map.open_candidates(*self._tols()):
            corner = self._corner_to_check()
            if corner is None:
                corner = self._corner_to_reach()
            if corner is None:
                corner = self._gap_to_hear()
            if corner is None:
                unresolved = self._unresolved()
                if unresolved and not self.plan and self._not_convex():
                    self._to_floor_plan()
                    corner = self._corner_to_reach() if self.map.polygon is not None else None
                elif not unresolved:
                    return self._closed()
                if corner is None and self.plan:
                    corner = self._explore()
                if corner is None:
                    n = len(self.map.confirmed)
                    args = (self.map.polygon, self.map.examined, self.places, self.images, n)
                    return Finish(False, not_closed_reason(unresolved, *args))
            self.goal, self.verifying = corner, True  # the next stop is for the closure's evidence
        elif self.map.polygon is not None:
            self.goal = self._corner_ahead()
            if self.goal is None:
                self.goal = self._follow_candidate()
        elif self.plan:
            self.goal = self._explore()
        else:
            self.goal = self._corner_ahead()
            if self.goal is None:
                self.goal = self.ahead_goal = self._gap_ahead()
        if self.goal is None and self.map.polygon is None and self.since_progress >= STUCK_STOPS:
            self.goal = self._follow_young()
        if self.stop_no >= self.cfg.max_stops:
            budget = f"step budget: {self.cfg.max_stops} stops without closing the room"
            return Finish(False, f"{budget}; {self._left_open()}")
        if not self.plan and self.since_progress >= STUCK_STOPS and self._stood_beyond_a_wall():
            self._to_floor_plan()  # the lines' convex room cannot hold where the robot stood: segments
            self.since_progress, self.goal = 0, self._explore()
        if self.since_progress >= self.cfg.no_progress_stops:
            return Finish(False, f"no progress: no new wall in {self.since_progress} stops; {self._left_open()}")
        self.extension = self._next_extension(walls)
        return self._next_move(walls)

    def _resume_transits(self) -> None:
        """Transits again once every contact is explained by a wall of the map: what stopped the robot was a
        wall not yet heard (``_back_off``), and the map has it now. The walls are heard from every corner the
        robot listens at, so one contact must not make it listen at every step for the rest of the mission.
        On a floor plan not closed yet, a contact is explained by a wall heard reflecting within reach of it."""
        if not self.transits and (self.map.polygon is not None or self.plan):
            self.transits = not self._odd_contacts(self.map.polygon)

    def _closed(self) -> Finish:
        """The success, saying which closure it rests on and what it set aside."""
        note = ""
        strays = [t for t in self.tracks if t.stray]
        if strays:
            note += (
                f"; apart from {len(strays)} echo(es) heard from one place and not from"
                f" {FOLLOW_TRIES} stops beside it (not walls)"
            )
        how = (
            "its walls, heard as segments, close a simple polygon (their lines' convex polygon left sound"
            " or a contact unexplained), every corner shown"
            if self.plan
            else "every wall meets two others (Theorem 1)"
        )
        if self.cfg.closure == "walls":
            how += f", every wall heard along its edge (no stretch over {WALL_GAP_M:g} m unheard)"
        return Finish(True, f"room closed: {how}, nothing heard inside it" + note)

    def _reflectors(self) -> bool:
        """Walls of the convex polygon with a parallel wall heard behind them, as often as a wall is
        confirmed (``planning.reflectors.walls_behind``): each is a surface inside the room, not its
        boundary; its track is kept (its later echoes are its, not a new wall's) but confirms nothing, and
        the wall behind gets a track of the views that heard it, so the polygon is built with it."""
        poly = self.map.polygon
        if self.plan or poly is None:
            return False
        changed = False
        for found in walls_behind(poly, self.map.examined, self.places, self.loud, self._tols()):
            w = poly.walls[found.index]
            track = next((t for t in self.tracks if not t.reflector and approx_equal(t.wall, w, *self._tols())), None)
            if track is None:
                continue
            track.reflector = True
            self.map.reflectors.append(track)
            behind = next((t for t in self.tracks if approx_equal(t.wall, found.wall, *self._tols())), None)
            if behind is None:  # heard before only where nothing stood in front of it: its views join that track
                behind = Track()
                self.tracks.append(behind)
            for k, v in found.views:  # stop k + 1 listened at places[k]
                if k + 1 not in behind.stops:
                    behind.views.append((k + 1, v))
                    behind.places.append(self.places[k].copy())
                    behind.driven_m.append(self.driven_m)
            changed = True
        if changed:
            return True
        for t in self.tracks:  # the other way round: the wall behind closed the polygon, the surface is inside it
            if t.reflector or t.stray or t.independent() < 2:
                continue
            w = t.wall
            if not any(approx_equal(w, e, *self._tols()) for e in poly.walls) and in_front(
                poly, w, self.map.examined, self._tols()
            ):
                t.reflector = True
                self.map.reflectors.append(t)
        return False

    def _not_convex(self) -> bool:
        """The convex polygon failed and the evidence says the room is not it: sound heard through one of
        its walls, or a contact inside it. Only then does the planner switch to the floor plan of segments,
        so no convex room the polygon maps is mapped any other way."""
        poly = self.map.polygon
        assert poly is not None
        listened = [g for g in self._unheard(poly) if self.gap_tries.get(self._gap_key(poly, g), 0) >= GAP_TRIES]
        return (
            bool(self._odd_contacts(poly))
            or bool(listened)
            or bool(heard_through(poly, self.map.examined, self.places, self.images))
        )

    def _stood_beyond_a_wall(self) -> bool:
        """A stop stood more than ``BEYOND_LINE_M`` outside a confirmed wall's line: the walls' half-planes do
        not hold the room (an L's reflex wall, confirmed from its other arm, whose line cuts the room), so
        no convex polygon of them will close it. Asked once ``STUCK_STOPS`` stops have brought no new wall: a
        robot beyond such a line is often cornered by it, every way out crossing it (its moves come out zero)."""
        return any(float(np.max(w.signed_distance(np.asarray(self.places)))) > BEYOND_LINE_M for w in self.map.walls())

    def _to_floor_plan(self) -> None:
        """Map the walls as segments from now on; corners given up on the convex polygon get their tries again
        (the way to them now goes round what blocked it). Reflectors are walls again: a floor plan's segments
        hold a step of the boundary as what it is (an L's reflex wall 0.5 m before the far one)."""
        self.plan = True
        for t in self.tracks:
            t.reflector = False
        self.map.reflectors.clear()
        self.reach_tries, self.reach_goal = {}, None
        self._heard_open()
        self._confirm()

    def _heard_open(self) -> None:
        """Keep where sound was heard through the polygon's walls: openings to go through (``_beyond_opening``)
        once the polygon that showed them has been replaced."""
        poly = self.map.polygon
        if poly is None:
            return
        for x, _ in heard_through(poly, self.map.examined, self.places, self.images):
            if not len(self.heard_open) or float(np.min(np.linalg.norm(self.heard_open - x, axis=1))) > 0.05:
                self.heard_open = np.vstack([self.heard_open, x])

    def _explore(self) -> np.ndarray | None:
        """Where to listen while the floor plan is open or unresolved: nearer a wall heard lately, else through an
        opening sound went through, else in front of the known walls' parts least listened to."""
        self._heard_open()
        goal = self.opening_goal = self._confirm_beyond()
        if goal is None:
            goal = self._beyond_opening()  # sets ``opening_goal`` itself
        if goal is None:
            goal = self.opening_goal = self._join_free_ends()
        if goal is None:
            goal = self.opening_goal = self._survey()
        return goal

    def _join_free_ends(self) -> np.ndarray | None:
        """The ends of heard parts that no wall meets (``free_ends``): listen in front of each, where the wall
        that turns there reflects, with the arms drawn in: there the walls beside may leave them no room (an
        L's short reflex wall, in the corner its arm's end wall makes), and on a short wall arms out put half
        their reflection points past its end. Each such place once; given up after ``CORNER_TRIES`` stops
        that got no nearer."""
        here = self.pose[:2]
        tries, before = 0, math.inf
        if self.join_goal is not None:
            q, before, tries = self.join_goal
            dist = float(np.linalg.norm(q - here))
            tries += dist > before - 0.05
            if dist <= ARRIVED_M * 1.5 or tries >= CORNER_TRIES:
                self.joined.append(q)
                self.join_goal, tries, before = None, 0, math.inf
        stands = [st for sts in self.stands for st in sts]
        points = []
        for end, out, inward in free_ends([seg for p in self.parts for seg in p]):
            for tight in (True, False):  # arms in: the wall that turns there may be short, its reflections few
                c = self._clearance(tight)
                q = end - END_BACK_M * out + (c + 0.1) * inward
                if all(st.distance(q) >= c for st in stands):
                    if all(float(np.linalg.norm(q - g)) > 0.3 for g in self.joined):
                        points.append((q, tight))
                    break
        if not points:
            self.join_goal = None
            return None
        goal = self.join_goal
        same = [p for p in points if goal is not None and float(np.linalg.norm(p[0] - goal[0])) < 0.3]
        q, self.tight = same[0] if same else min(points, key=lambda p: float(np.linalg.norm(p[0] - here)))
        if not same:
            tries, before = 0, math.inf
        self.join_goal = (q, min(before, float(np.linalg.norm(q - here))), tries)
        return q

    def _survey(self) -> np.ndarray | None:
        """Nothing heard to follow: listen in front of the part of a known wall farthest from every stop so
        far (its ends and its middle, the clearance and half a metre in), where walls not yet heard meet it;
        None once every such place is within a metre of a stop."""
        inset = clearance(self.cfg) + 0.5
        points = [
            seg.at(t) - inset * seg.normal
            for parts in self.parts
            for seg in parts
            for t in (seg.lo_m, (seg.lo_m + seg.hi_m) / 2, seg.hi_m)
        ]
        here = self.pose[:2]
        if self.survey_goal is not None:  # one try more unless the last move got nearer
            nearer = float(np.linalg.norm(self.survey_goal[0] - here)) < self.survey_goal[1] - 0.05
            self.survey_tries += not nearer
            if self.survey_tries >= CORNER_TRIES:
                self.surveyed.append(self.survey_goal[0])
        places = np.asarray(self.places)
        far = [
            (bool(self._reachable(here, q)), float(np.min(np.linalg.norm(places - q, axis=1))), q)
            for q in points
            if all(float(np.linalg.norm(q - g)) > 0.5 for g in self.surveyed)
        ]
        far = [f for f in far if f[1] > 1.0]
        if not far:
            self.survey_goal = None
            return None
        _, _, q = max(far, key=lambda f: (f[0], f[1]))  # the farthest the robot can drive straight to, first
        if self.survey_goal is None or float(np.linalg.norm(q - self.survey_goal[0])) > 1e-6:
            self.survey_tries = 0
        self.survey_goal = (q, float(np.linalg.norm(q - here)))
        return q

    def _corrected(self, odometry: np.ndarray) -> np.ndarray:
        xy = self.fix[:2] + rotation(self.fix[2]) @ odometry[:2]
        return np.array([xy[0], xy[1], odometry[2] + self.fix[2]])

    def _relocalise(self, odometry: np.ndarray, fo: list) -> None:
        """Correct the odometry's drift on the walls already tracked (from earlier stops).

        Wheels slip and headings drift (~0.5 degree per metre): views of one wall from
        stops a few metres apart would disagree by more than the confirmation tolerance,
        and walls from different stops would not meet where the room's corners are. A
        wall seen again fixes the heading (its normal) and the position along its normal
        (its offset); two non-parallel ones fix the whole pose. A correction needs two
        walls that agree on it, or one wall heard from ``TRUSTED_VIEWS`` places (a single
        match with a young track may be a stray image: in clean polygon rooms such
        matches moved whole maps by centimetres), or one young wall whose correction the
        base's odometry spec explains (``DRIFT_SIGMAS`` times its drift over the path since
        that wall's last view: a stray match moves the pose by more than drift can; with
        exact odometry, no young single match corrects), and one within the views' own
        scatter is left alone (applied, it walks the map at random).
        """
        pairs = []
        for _, local in fo:
            w = transform(local, self.pose)
            for t in self.tracks:
                if self.stop_no not in t.stops and approx_equal(
                    t.wall, w, math.radians(MATCH_ANGLE_DEG), MATCH_OFFSET_M
                ):
                    pairs.append(Match(local, t.wall, len(t.views), t.independent(), self.driven_m - t.driven_m[-1]))
                    break
        young = len(pairs) == 1 and pairs[0].places < TRUSTED_VIEWS  # one young track: a stray, or drift
        bound = self._drift_bound(pairs[0].since_m) if young else None
        if not pairs or (bound is not None and max(bound) == 0.0):
            return
        dth = np.array(
            [math.remainder(p.track.angle_rad - transform(p.local, self.pose).angle_rad, 2 * math.pi) for p in pairs]
        )
        agree = np.abs(dth - np.median(dth)) <= math.radians(AGREE_DEG) / 2
        if agree.sum() < min(2, len(pairs)):
            return
        pairs = [p for p, ok in zip(pairs, agree, strict=True) if ok]
        weights = np.array([p.views for p in pairs], dtype=float)
        turn = float(np.average(dth[agree], weights=weights))
        if abs(turn) > math.radians(MAX_DRIFT_DEG):
            return
        pose = self.pose + np.array([0.0, 0.0, turn])
        a = np.array([p.track.normal for p in pairs])
        b = np.array([p.track.offset_m - transform(p.local, pose).offset_m for p in pairs])
        # along the normals seen only: near-parallel walls (a corridor) fix no position along their lines
        shift = np.linalg.lstsq(a * weights[:, None], b * weights, rcond=math.tan(math.radians(FIX_CROSS_DEG) / 2))[0]
        moved = float(np.linalg.norm(shift))
        if moved > MAX_DRIFT_M or float(np.max(np.abs(a @ shift - b))) > AGREE_M:
            return
        if abs(turn) < math.radians(MIN_DRIFT_DEG) and moved < MIN_DRIFT_M:
            return
        if bound is not None and (abs(turn) > bound[0] or moved > bound[1]):
            return
        self.pose = pose + np.array([shift[0], shift[1], 0.0])
        turned = self.pose[2] - odometry[2]
        self.fix = np.array([*(self.pose[:2] - rotation(turned) @ odometry[:2]), turned])
        self.map.stops[-1] = self.pose.copy()

    def _drift_bound(self, driven_m: float) -> tuple[float, float]:
        """The largest heading (rad) and position (m) error the odometry may gather over ``driven_m``."""
        turn = DRIFT_SIGMAS * math.radians(self.cfg.heading_drift_deg_per_m) * driven_m
        return turn, DRIFT_SIGMAS * self.cfg.odometry_error_frac * driven_m + turn * driven_m

    def _move(self, dx: float, dy: float) -> Move:
        """A displacement in the map frame, as the odometry (which the base follows) sees it."""
        self.heading_for = np.array([dx, dy]) / max(math.hypot(dx, dy), 1e-9)
        return Move(*rotate(dx, dy, -self.fix[2]), face=True, arms_m=self._arms(self.tight))

    def _arms(self, tight: bool) -> float | None:
        """The arms' extension for a tight place (drawn in to their shortest); None: as they are."""
        return min(self.cfg.extensions_m) if tight else None

    def _clearance(self, tight: bool | None = None) -> float:
        """The clearance kept at a tight place or not (by default, the move under way's): the arms' full
        reach, or drawn in."""
        return clearance(self.cfg, self._arms(self.tight if tight is None else tight))

    def _add_view(self, w: Wall) -> None:
        here = self.pose[:2].copy()
        for t in self.tracks:
            if approx_equal(t.wall, w, *self._tols()):
                if self.stop_no not in t.stops:
                    t.views.append((self.stop_no, w))
                    t.misses = 0
                    t.places.append(here)
                    t.driven_m.append(self.driven_m)
                return
        self.tracks.append(Track([(self.stop_no, w)], [here], [self.driven_m]))

    def _confirm(self) -> None:
        """Tracks seen from three stops become walls; the polygon is rebuilt from them."""
        confirmed = [(t, t.wall) for t in self.tracks if t.independent() >= 3 and not t.reflector]
        walls = [w for _, w in confirmed]
        if self.plan:  # walls as segments: the lines of a reflex corner's walls cut the room
            poly = self._floor_plan(walls)
            if poly is None:  # walls a chain of echoes may have put past the room: without them, farthest first
                places = np.asarray(self.places).reshape(-1, 2)
                away = [float(np.mean(np.abs(w.signed_distance(places)))) if len(places) else 0.0 for w in walls]
                heard = self.parts
                chained = sorted(chained_walls(walls), key=lambda k: -away[k])
                for out in itertools.chain.from_iterable(
                    itertools.combinations(chained, n) for n in range(1, min(len(chained), MAX_CHAINED) + 1)
                ):
                    poly = self._floor_plan([w for k, w in enumerate(walls) if k not in out])
                    if poly is not None and not any(  # a wall heard inside that plan says the plan is wrong
                        inside_clear(poly, seg.at((seg.lo_m + seg.hi_m) / 2), CHAIN_INSIDE_M)
                        for k in out
                        for seg in heard[k]
                    ):
                        confirmed = [c for k, c in enumerate(confirmed) if k not in out]
                        break
                else:
                    poly = self._floor_plan(walls)
        else:
            poly = room_polygon(walls, drop_redundant=True)
            if poly is not None:  # keep the walls that bound the room
                confirmed = [(t, w) for t, w in confirmed if any(w is e for e in poly.walls)]
        self.map.confirmed = [ConfirmedWall(w, list(t.views)) for t, w in confirmed]
        self.map.polygon = poly

    def _floor_plan(self, walls: list[Wall]) -> Polygon | None:
        """The floor plan ``walls`` close, from their own echoes, keeping where they were heard and where sound
        went through them (``parts``, ``stands``, ``through``)."""
        mine = echo_paths(confirmed_echoes(walls, self.map.examined, self._tols()))
        self.through = openings(walls, mine, *self._tols())
        self.parts = [segments_of(w, mine, *self._tols()) for w in walls]
        self.stands = [stretches_of(w, p) for w, p in zip(walls, self.parts, strict=True)]
        return close_floor_plan([seg for p in self.parts for seg in p], self.through)

    def _corner_ahead(self) -> np.ndarray | None:
        """While walls heard are not yet confirmed (none is, or some the confirmed polygon leaves open) and the
        room is mapped as convex: listen next where the polygon of every wall heard so far has a corner to
        check (``_corner_to_check``), not in its middle nor back where a candidate was heard. A corner's
        check is a stop beside two walls, which hears them and most others again: confirmation and checks
        are done by the same stops."""
        if self.plan:  # a floor plan's walls' lines cut the room: their convex polygon is not it
            return None
        poly = self._heard_polygon()
        return None if poly is None else self._corner_to_check(poly)

    def _heard_polygon(self) -> Polygon | None:
        """The convex polygon of every wall heard so far but the strays, confirmed or not."""
        heard = [t.wall for t in self.tracks if not (t.stray or t.reflector)]
        return room_polygon(heard, drop_redundant=True) if len(heard) >= 3 else None

    def _gap_ahead(self) -> np.ndarray | None:
        """Closure 'walls', while the walls heard are not yet confirmed and no corner of their polygon is to be
        checked: the next stop where that polygon predicts the most of its unheard stretches heard
        (``_gap_point_predicted``), not a step towards its middle. The stops that confirm a convex room's
        walls are then spread over it, and hear more of their edges than three stops half a metre apart;
        after them, steps again (in a room that is not convex, stops far apart hear different walls and
        confirm none)."""
        if self.cfg.closure != "walls" or self.stop_no >= AHEAD_STOPS:
            return None
        poly = self._heard_polygon()
        if poly is None:
            return None
        todo = {self._gap_key(poly, g): g for g in self._unheard(poly)}
        best = self._gap_point_predicted(poly, todo, clearance(self.cfg) + 0.1) if todo else None
        return None if best is None else best[1]

    def _corner_to_check(self, poly: Polygon | None = None) -> np.ndarray | None:
        """Where to listen next for a short wall at a corner; None when every corner is shown real.

        The robot keeps going to a corner's listening point until it gets there (or stops
        getting closer); each arrival is one try, and a corner gets ``CORNER_TRIES``. Chamfers
        whose strips the robot fits in none of (an acute corner's) are ruled out only by echoes
        reflecting near the corner: they get one try more, from in front of the corner, unless
        a stop already listened there.
        """
        poly = self.map.polygon if poly is None else poly
        assert poly is not None
        left = self._chamfers_left(poly)
        here = self.pose[:2]
        todo: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, int]] = {}  # corner, where to listen, tries
        drawn_in: set[tuple[int, int]] = set()  # ... listened for with the arms drawn in
        self.unchecked = []  # from the evidence as it stands: a later stop may show a given-up corner free
        for ch in left:
            key = corner_key(ch.apex)
            if self.plan:  # the lines of a floor plan's walls cut it: a point inside it, clear of its edges
                inside = in_front_of(poly, ch.corner, 0.75)
                fits = lambda q: inside_clear(poly, q, clearance(self.cfg))  # noqa: E731
                point = listening_point(ch, inside, clearance(self.cfg), fits=fits)
            else:
                point = listening_point(ch, poly.corners.mean(axis=0), clearance(self.cfg), poly.walls)
            limit = CORNER_TRIES
            if point is None:  # no strip to stand in: hear both walls reflecting as near the corner as it can,
                # in a convex room with the arms drawn in (with them out an acute corner keeps the robot so
                # far back that both walls reflect beyond a metre's chamfer; a floor plan's narrow arm
                # is not such a corner, and its corners are listened for with the arms out)
                arms_in = not self.plan
                point = in_front_of(poly, ch.corner, self._clearance(arms_in) + 0.05)
                done = any(np.linalg.norm(p - point) <= ARRIVED_M for p in self.places)
                limit = 0 if done else CORNER_TRIES + 1
                if arms_in:
                    drawn_in.add(key)
            todo[key] = (ch.apex, point, limit)
        if self.corner_goal is not None:
            nearer = approaching(self.corner_goal, todo, here)
            if nearer is not None:
                self.corner_goal, self.tight = nearer, nearer[0] in drawn_in
                return nearer[1]
            key = self.corner_goal[0]
            self.corner_tries[key] = self.corner_tries.get(key, 0) + 1  # arrived, or no nearer: a try
        for key in [k for k, (_, _, limit) in todo.items() if self.corner_tries.get(k, 0) >= limit]:
            del todo[key]
            self.unchecked.append(key)
        if not todo:
            self.corner_goal = None
            return None
        key, (_, point, _) = min(todo.items(), key=lambda kv: float(np.linalg.norm(kv[1][0] - here)))
        self.corner_goal, self.tight = (key, point, float(np.linalg.norm(point - here))), key in drawn_in
        return point

    def _unresolved(self) -> str:
        """What the evidence leaves open in a closed polygon whose every corner was visited: corners not
        shown free of a short wall, contacts no wall of the polygon explains (an L-shaped room's
        reflex corner, bumped into on the way to a corner the polygon has and the room has not), and
        neighbouring walls so nearly parallel that they may be one wall confirmed twice (odometry
        drift the relocalisation did not catch: seen in noisy3d, 24 cm off). On a floor plan, also sound
        heard through its walls among the stops' strong clusters (``heard_through`` on them, from two
        places): the convex polygon names that only in a failure, as it fires now and then in convex
        rooms; a floor plan was entered on such evidence, and closes only where none is left. Faint
        images are left out: a U's late echoes (beyond the third order) read as walls 10 m past its
        arms' unheard ends. The convex polygon holds against a wall heard beyond it as strongly and from
        as many places as a wall is confirmed (``walls_beyond``: a T's stem through its bar's wall)."""
        poly = self.map.polygon
        assert poly is not None
        why = []
        if self.unchecked:
            where = ", ".join(f"({x / 20:.2f}, {y / 20:.2f})" for x, y in self.unchecked)
            why.append(f"corners at {where} m (start frame) not shown free of a wall of {MIN_WALL_M} m or more")
        odd = self._odd_contacts(poly)
        if odd:
            reach_m = clearance(self.cfg) + CONTACT_SLACK_M
            where = ", ".join(f"({x:.2f}, {y:.2f})" for x, y in sorted(odd))
            why.append(f"contact at {where} m (start frame) more than {reach_m:.2f} m from every wall of the map")
        open_corners = self._corners_unreached(poly)
        if open_corners:
            why.append(unreached_reason(open_corners))
        gaps = self._unheard(poly)
        if gaps:
            why.append(unheard_reason(poly, gaps, WALL_GAP_M))
        n = len(poly.walls)
        for i in range(n):
            a, b = poly.walls[i], poly.walls[(i + 1) % n]
            turn = math.degrees(abs(angle_diff(a.angle_rad, b.angle_rad)))
            if turn < SHALLOW_DEG:
                x, y = poly.corners[(i + 1) % n]
                why.append(
                    f"walls meeting at ({x:.2f}, {y:.2f}) m turn by {turn:.1f} degrees only: one wall heard twice"
                    f" through drift, or a corner too shallow to tell (under {SHALLOW_DEG:g})"
                )
        if self.plan and heard_through(poly, self.map.examined, self.places, self.loud):
            why.append("sound heard through the floor plan's walls")
        elif not self.plan:
            beyond = beyond_reason(walls_beyond(poly, self.map.examined, self.places, self.loud))
            if beyond:
                why.append(beyond)
        return "; ".join(why)

    def _odd_contacts(self, poly: Polygon | None) -> set[tuple[float, float]]:
        """Contacts no wall of ``poly`` explains: something unmapped stands there. On a floor plan not closed
        (``poly`` None), the walls are where they were heard reflecting. A reflector explains a contact
        beside the stretch it was heard on (the robot ran into the shelf it heard)."""
        reach_m = clearance(self.cfg) + CONTACT_SLACK_M
        heard = [st for sts, parts in zip(self.stands, self.parts, strict=True) if parts for st in sts]
        surfaces = [(r.wall, heard_stretch(r.wall, self.map.examined, self._tols())) for r in self.map.reflectors]

        def away(c: np.ndarray) -> float:
            if poly is None:
                return min((st.distance(c) for st in heard), default=math.inf)
            if self.plan:  # a floor plan's walls are its edges: their lines go on through the room
                return edge_distance(poly, c)
            walls = min(abs(float(w.signed_distance(c)[0])) for w in poly.walls)
            return min([walls, *(surface_distance(w, span, c) for w, span in surfaces)])

        return {(round(float(c[0]), 2), round(float(c[1]), 2)) for c in self.contacts if away(c) > reach_m}

    def _left_open(self) -> str:
        """What a mission cut short (its stop budget, or no progress) leaves open, with what it confirmed."""
        poly = self.map.polygon
        n = len(self.map.confirmed)
        if poly is None:
            if self.plan:
                return f"{n} walls confirmed, whose heard stretches close no floor plan (the room not convex)"
            return f"{n} walls confirmed, whose lines close no polygon"
        if self.map.open_candidates(*self._tols()):
            return f"{n} walls confirmed, and echoes heard inside their polygon that no stop has explained"
        pending = [ch.apex for ch in self._chamfers_left(poly) if corner_key(ch.apex) not in self.unchecked]
        where = ", ".join(f"({x:.2f}, {y:.2f})" for x, y in pending)
        why = []
        if pending:
            why.append(f"corners at {where} m (start frame) not yet shown free of a wall of {MIN_WALL_M} m or more")
        unresolved = self._unresolved()
        if unresolved:
            why.append(unresolved)
        return "; ".join([*why, f"{n} walls confirmed"])

    def _chamfers_left(self, poly: Polygon) -> list[Chamfers]:
        """The chamfers the evidence leaves possible at the polygon's corners (``possible_chamfers``)."""
        return possible_chamfers(
            poly.corners,
            self.places,
            self.images,
            np.asarray(self.visited),
            MIN_WALL_M,
            self.cfg.robot_radius_m,
            wall_reach(poly, self.map.examined),
            reflex=reflex_corners(poly) if self.plan else (),
        )

    def _corner_to_reach(self) -> np.ndarray | None:
        """Where to listen next for a corner's two walls, when no echo showed them reaching it: in front
        of it, as near as the robot's clearance lets it stand, where each wall's first-order echo comes
        back from beside the corner. ``REACH_TRIES`` arrivals per corner, then it is left open (and said)."""
        poly = self.map.polygon
        assert poly is not None
        here = self.pose[:2]
        unreached = self._corners_unreached(poly)
        across = self._echo_across(poly, unreached)
        if across is not None:
            return across
        todo = {}
        for c in unreached:
            key = corner_key(c)
            if self.reach_tries.get(key, 0) < REACH_TRIES:
                todo[key] = c
        kept = next_try(self.reach_goal, self.reach_tries, todo, here, REACH_TRIES)
        if kept is not None:
            self.reach_goal = kept
            return kept[1]
        if not todo:
            self.reach_goal = None
            return None
        key, c = min(todo.items(), key=lambda kc: float(np.linalg.norm(kc[1] - here)))
        k = int(np.argmin(np.linalg.norm(poly.corners - c, axis=1)))
        tries = self.reach_tries.get(key, 0)
        if is_reflex(poly, k):  # the room outside the angle: in front of one wall, then the other
            point = reflex_listening_points(poly, k, clearance(self.cfg))[tries % 2]
        else:
            point = in_front_of(poly, k, clearance(self.cfg) + 0.05, 0.25 * tries)  # a try again: farther in
        self.reach_goal = (key, point, float(np.linalg.norm(point - here)))
        return point

    def _echo_across(self, poly: Polygon, unreached: list[np.ndarray]) -> np.ndarray | None:
        """A step for the corners whose own echo was heard, but not from places apart across both their
        walls (``corner_echo_shown``): from one step across, the next stop hears it again or not, where
        walking to the corner would cost stops. The way that crosses the most of them, nearest the middle;
        once per corner."""
        due = []
        for c in unreached:
            key = corner_key(c)
            if key in self.across_done:
                continue
            k = int(np.argmin(np.linalg.norm(poly.corners - c, axis=1)))
            heard = corner_echo_places(poly, k, self.places, self.images)
            if heard:
                due.append((key, k, heard))
        if not due:
            return None
        here, middle = self.pose[:2], poly.corners.mean(axis=0)
        best: tuple[tuple[int, float], np.ndarray, list[tuple[int, int]]] | None = None
        for a in np.arange(ACROSS_WAYS) * (2 * math.pi / ACROSS_WAYS):
            q = here + ACROSS_STEP_M * np.array([math.cos(a), math.sin(a)])
            if not inside_clear(poly, q, clearance(self.cfg)):
                continue
            crossed = [key for key, k, heard in due if any(echo_crosses(poly, k, p, q) for p in heard)]
            score = (len(crossed), -float(np.linalg.norm(q - middle)))
            if crossed and (best is None or score > best[0]):
                best = (score, q, crossed)
        if best is None:
            return None
        self.across_done.update(best[2])
        self.across_goal = best[1]
        return best[1]

    def _corners_unreached(self, poly: Polygon) -> list[np.ndarray]:
        return corners_unreached(poly, self.map.examined, self.places, self.images)

    def _unheard(self, poly: Polygon) -> list[tuple[int, float, float]]:
        """Closure 'walls': the stretches of ``poly``'s edges (the map's, or the walls heard before they are
        confirmed) no echo was heard reflecting from, over ``WALL_GAP_M``; none otherwise."""
        if self.cfg.closure != "walls":
            return []
        memo = self.unheard_memo  # a stop asks up to three times (where to go, why not closed, not convex?)
        if memo is None or memo[0] is not poly or memo[1] != (len(self.map.examined), len(self.places)):
            found = unheard_stretches(
                poly, self.map.examined, self.places, self.images, WALL_GAP_M, max(self.cfg.extensions_m)
            )
            memo = self.unheard_memo = (poly, (len(self.map.examined), len(self.places)), found)
        return memo[2]

    def _gap_key(self, poly: Polygon, gap: tuple[int, float, float]) -> tuple[int, int]:
        return corner_key(stretch_middle(poly, gap))

    def _gap_to_hear(self) -> np.ndarray | None:
        """Closure 'walls': where to listen next for a stretch of a wall's edge not heard reflecting: in front
        of its middle, the clearance and half a metre in, where the wall's first-order echo comes back from
        that stretch if the wall stands there. ``GAP_TRIES`` arrivals per stretch; one left unheard after
        them is an opening, or left open (and said). Where to stand: ``_gap_point``."""
        poly = self.map.polygon
        assert poly is not None
        here = self.pose[:2]
        todo = {}
        for gap in self._unheard(poly):
            key = self._gap_key(poly, gap)
            if self.gap_tries.get(key, 0) < GAP_TRIES:
                todo[key] = gap
        kept = next_try(self.gap_goal, self.gap_tries, todo, here, GAP_TRIES)
        if kept is not None:
            self.gap_goal = kept
            return kept[1]
        if not todo:
            self.gap_goal = None
            return None
        key, point = self._gap_point(poly, todo)
        self.gap_goal = (key, point, float(np.linalg.norm(point - here)))
        return point

    def _gap_point(
        self, poly: Polygon, todo: dict[tuple[int, int], tuple[int, float, float]]
    ) -> tuple[tuple[int, int], np.ndarray]:
        """On the convex polygon, ``_gap_point_predicted``'s place. On a floor plan (or where no place is
        predicted to serve): a place in front of as many unheard stretches as it can be (a rectangle's stop
        hears all four walls: it can stand in front of a stretch of two of them at once), the nearest of
        those, keyed by the first stretch it was made for. The places tried: in front of each stretch's
        middle, the clearance and half a metre in, and where two such normals of edges that are not parallel
        cross, if it keeps the clearance inside the map."""
        c = clearance(self.cfg)
        if not self.plan:
            best = self._gap_point_predicted(poly, todo, c + 0.1)
            if best is not None:
                return best
        rays = {key: (stretch_middle(poly, g), inward_normal(poly, g[0])) for key, g in todo.items()}
        places = [(key, m + (c + 0.5) * u) for key, (m, u) in rays.items()]
        for (k1, (m1, u1)), (_, (m2, u2)) in itertools.combinations(rays.items(), 2):
            det = float(u1[0] * -u2[1] + u2[0] * u1[1])
            if abs(det) > 0.5:  # not parallel: m1 + s u1 = m2 + r u2
                s_, _r = np.linalg.solve(np.array([[u1[0], -u2[0]], [u1[1], -u2[1]]]), m2 - m1)
                places.append((k1, m1 + s_ * u1))
        here = self.pose[:2]

        def served(p: np.ndarray) -> int:
            n = 0
            for k, t0, t1 in todo.values():
                a, b = poly.corners[k], poly.corners[(k + 1) % len(poly.walls)]
                t = float((p - a) @ (b - a)) / float(poly.sides[k])
                n += t0 + 0.25 < t < t1 - 0.25
            return n

        ok = [(key, p) for key, p in places if inside_clear(poly, p, c + 0.1)] or places[: len(rays)]
        return max(ok, key=lambda kp: (served(kp[1]), -float(np.linalg.norm(kp[1] - here))))

    def _gap_point_predicted(
        self, poly: Polygon, todo: dict[tuple[int, int], tuple[int, float, float]], keep_m: float
    ) -> tuple[tuple[int, int], np.ndarray] | None:
        """On the convex polygon: the place, on a grid over it ``keep_m`` clear of its edges, from which the
        map predicts the most of the unheard stretches heard, in reflection points still needed (a stretch
        of ``g`` metres needs ``ceil(g / WALL_GAP_M) - 1``), the nearest of those; keyed by the first stretch
        it serves. Predicted: each wall's first-order echo, reflecting for each microphone up to half the
        arms' reach either side of the foot of the perpendicular (the higher orders' paths to microphones
        round the stop spread too far to show a wall's point: ``sure_bounces``). None if no place is
        predicted to serve one."""
        lo, hi = poly.corners.min(axis=0), poly.corners.max(axis=0)
        xs = np.arange(lo[0] + keep_m, hi[0] - keep_m + 1e-9, GAP_GRID_M)
        ys = np.arange(lo[1] + keep_m, hi[1] - keep_m + 1e-9, GAP_GRID_M)
        grid = np.array([q for q in itertools.product(xs, ys) if inside_clear(poly, np.array(q), keep_m)])
        if not len(grid):
            return None

        def needed(g: np.ndarray) -> np.ndarray:
            return np.maximum(0, np.ceil(g / WALL_GAP_M - 1e-9) - 1)

        reach_m = max(self.cfg.extensions_m)
        bounces: list[tuple[int, np.ndarray, np.ndarray]] = []
        for k in range(len(poly.walls)):
            at, ok = chain_bounces(poly, grid, (k,))
            bounces += [(k, at[:, 0] + f * reach_m, ok) for f in (-0.5, -0.25, 0.0, 0.25, 0.5)]
        gain = np.zeros(len(grid))
        first = np.full(len(grid), -1)
        for n_key, (k, t0, t1) in enumerate(todo.values()):
            ts = [np.where(ok & (at > t0) & (at < t1), at, t0) for kk, at, ok in bounces if kk == k]
            cuts = np.sort(np.column_stack([np.full(len(grid), t0), *ts, np.full(len(grid), t1)]), axis=1)
            g = needed(np.array([t1 - t0]))[0] - needed(np.diff(cuts, axis=1)).sum(axis=1)
            gain += np.maximum(g, 0)
            first = np.where((g > 0) & (first < 0), n_key, first)
        dist = np.linalg.norm(grid - self.pose[:2], axis=1)
        order = np.lexsort((dist, -gain))
        best = int(order[0])
        if gain[best] <= 0:
            return None
        return list(todo)[int(first[best])], grid[best]

    def _confirm_beyond(self) -> np.ndarray | None:
        """A wall heard lately, not yet from three places, where the plan is open: listen to it again
        (``_listen_again``)."""
        young = [t for t in self._unconfirmed() if not t.stray and self.stop_no - max(t.stops) <= YOUNG_RECENT_STOPS]
        for t in sorted(young, key=lambda t: (-t.independent(), -len(t.views), -max(t.stops))):
            point = self._listen_again(t)
            if point is not None:
                return point
        return None

    def _listen_again(self, t: Track) -> np.ndarray | None:
        """Where to hear candidate ``t`` again on a floor plan: nearer to it, on the way its echo came (a wall
        heard through an opening is heard from the far side of it), else beside where it was heard, along
        it; never where the way there meets a wall of the map. Where the walls beside leave the arms no
        room (a short wall, heard from a tight place), with the arms drawn in: first farther back, within
        the stretch it was heard along (a short wall's reflection points stay on it there; three places
        on one line along its normal tell it from a corner's image unless the corner is on that line),
        then just past the places. None if no such place can be reached."""
        here = self.pose[:2]
        w = t.wall
        tangent = np.array([-w.normal[1], w.normal[0]])
        k = len(t.places) + t.misses
        gap = -float(w.signed_distance(t.places[-1])[0])  # how far inside the wall it was heard from
        tight_heard = any(float(np.linalg.norm(t.places[-1] - q)) < ARRIVED_M for q in self.tight_places)
        # arms drawn in first where it was heard so, or where two stops with them out missed it
        for tight in (True, False) if tight_heard or t.misses >= 2 else (False, True):
            c = self._clearance(tight)
            nearer = min(0.5 * k, gap - c - 0.1)
            points = [t.places[-1] + nearer * w.normal] if nearer >= 0.2 else []
            if tight:  # a short wall: just past the places it was heard from, either way, or back from it
                along = [float(q @ tangent) for q in t.places]
                past = [
                    t.places[-1] + (x - float(t.places[-1] @ tangent)) * tangent
                    for x in (max(along) + TIGHT_STEP_M, min(along) - TIGHT_STEP_M)
                ]
                back = max(-float(w.signed_distance(q)[0]) for q in t.places) + TIGHT_STEP_M
                q = (max(along) + min(along)) / 2 * tangent + (float(w.offset_m) - back) * w.normal
                points += [q, *past]  # back first: past the places, a short wall's reflections run off its end
            else:
                points += [t.places[-1] + sign * 0.4 * k * tangent for sign in (1.0, -1.0)]
            # a place it was heard from already adds nothing (two such places, each the other's next, and
            # the robot went back and forth between them, the wall never heard from a third)
            new = [q for q in points if all(float(np.linalg.norm(q - p)) >= TIGHT_STEP_M for p in t.places)]
            points = [q for q in new if self._reachable(here, q, c)]
            if points:
                self.following, self.tight = (t, points[0]), tight
                return points[0]
        return None

    def _reachable(self, here: np.ndarray, q: np.ndarray, clearance_m: float | None = None) -> bool:
        """``q`` reached from ``here`` in a straight line, the clearance kept from every wall where it stands."""
        d = q - here
        dist = float(np.linalg.norm(d))
        c = clearance(self.cfg) if clearance_m is None else clearance_m
        return dist < 1e-6 or clear_run(here, d / dist, [st for sts in self.stands for st in sts], c, dist) >= dist

    def _beyond_opening(self) -> np.ndarray | None:
        """Sound went through a wall's line: go through there, square in front of the opening first, and
        listen beyond it. One crossing at a time, kept until it is done (the robot there, or no nearer:
        after ``CORNER_TRIES`` stops that got no nearer it is given up)."""
        here = self.pose[:2]
        if self.crossing is not None:
            mid, near, far, through, tries, before = self.crossing
            goal = far if through else near
            dist = float(np.linalg.norm(goal - here))
            tries += dist > before - 0.05
            if dist <= ARRIVED_M * 3 and not through:
                self.crossing = (mid, near, far, True, 0, float(np.linalg.norm(far - here)))
                self.opening_goal = far
                return far
            if dist <= ARRIVED_M * 3 or tries >= CORNER_TRIES:
                self.crossed.append(mid)
                self.crossing = None
            else:
                self.crossing = (mid, near, far, through, tries, min(dist, before))
                self.opening_goal = goal
                return goal
        todo = [
            c
            for c in opening_crossings(
                self.map.walls(), np.vstack([self.through, self.heard_open]), here, clearance(self.cfg)
            )
            if all(float(np.linalg.norm(c[0] - m)) > 1.0 for m in self.crossed)
        ]
        if not todo:
            return None
        mid, near, far = min(todo, key=lambda c: float(np.linalg.norm(c[1] - here)))
        self.crossing = (mid, near, far, False, 0, float(np.linalg.norm(near - here)))
        self.opening_goal = near
        return near

    def _count_miss(self) -> None:
        """The stop the last move went to for a candidate: if it did not hear it there, one miss more. A stop
        short of that point, nearer than any before, is on the way and no miss (a move is one step: a miss
        counted on the way would send the next step back, and the candidate be set aside unheard)."""
        sent, self.following = self.following, None
        if sent is not None and self.stop_no not in sent[0].stops:
            t, point = sent
            dist = float(np.linalg.norm(point - self.pose[:2]))
            if dist > ARRIVED_M * 1.5 and dist < t.nearest_m - 0.05:
                t.nearest_m = dist
            else:
                t.misses, t.nearest_m = t.misses + 1, math.inf
        elif sent is not None:
            sent[0].nearest_m = math.inf
        self.map.strays = [t.wall for t in self.tracks if t.stray]

    def _follow_candidate(self) -> np.ndarray | None:
        """A candidate that cuts the room, heard from too few places: step along its strip to hear it again."""
        poly = self.map.polygon
        assert poly is not None
        for t in self._unconfirmed():
            if t.stray or np.all(t.wall.signed_distance(poly.corners) <= 1e-3):
                continue  # not a wall, or it cuts nothing off the room
            point = self._listen_again(t) if self.plan else None
            if point is not None:  # on a floor plan, where the robot can stand (its strip may cross a wall)
                return point
            point = t.strip_step()
            self.following = (t, point)
            return point
        return None

    def _follow_young(self) -> np.ndarray | None:
        """An open room and no new wall for a while: go back to hear again the young wall nearest to
        confirmation (the push away from the walls heard would drive the robot off a wall it just heard
        from afar, the only place that far wall's echo stood out of the noise)."""
        young = [t for t in self._unconfirmed() if self.stop_no - max(t.stops) <= YOUNG_RECENT_STOPS]
        if not young:
            return None
        t = max(young, key=lambda t: (t.independent(), len(t.views), max(t.stops)))
        gap = -float(t.wall.signed_distance(t.places[-1])[0])  # how far inside the wall it was heard from
        return t.strip_step(max(0.0, gap - YOUNG_LISTEN_M))  # a far wall is heard better from nearer

    def _unconfirmed(self) -> list[Track]:
        """Tracks heard from fewer than three places that no confirmed wall already stands for."""
        confirmed = self.map.walls()
        return [
            t
            for t in self.tracks
            if t.independent() < 3 and not any(approx_equal(t.wall, c, *self._tols()) for c in confirmed)
        ]

    def _next_extension(self, walls: list[Wall]) -> float:
        """Shorter arms where two walls meet within a metre: the corner's echoes crowd there; drawn in at a
        tight place."""
        if self.tight:
            return min(self.cfg.extensions_m)
        near = [w for w in walls if abs(float(w.signed_distance(self.pose[:2])[0])) < 1.0]
        for i in range(len(near)):
            for j in range(i + 1, len(near)):
                if abs(math.sin(near[i].angle_rad - near[j].angle_rad)) > 0.5:
                    return min(self.cfg.extensions_m)
        return max(self.cfg.extensions_m)

    def _back_off(self) -> Move:
        """A transit step ended in contact: something the map lacks stands there. Back the way the robot
        came (free: it just drove it), to where the thing's echo comes back clear of the direct sound
        (a wall at the arms' reach reflects into the direct path of the nearest microphone), listen
        there, and listen after every step until the map explains the contact (``_resume_transits``)."""
        assert self.transit is not None
        d = self.transit[0] - self.pose[:2]
        d /= max(float(np.linalg.norm(d)), 1e-9)
        self.transit, self.transits, self.backing = None, False, True
        return self._move(*(-BACK_OFF_M * d))

    def _step_to(self, goal: np.ndarray, obstacles: list[Wall]) -> Move | None:
        """The next step to listening point ``goal``, or None once there (or blocked: the robot listens where
        it is).

        A listening point is chosen in the polygon of the walls heard: the way there crosses the room
        they bound, and a stop on it would only hear them again. So the robot drives
        there in steps (each one a base move, its contact sensed) and listens on arrival, or sooner
        where the odometry's spec lets it drift by more than ``TRANSIT_DRIFT_M`` since the last stop
        (half of what relocalisation matches a wall across: past it, views of one wall disagree and
        are confirmed as two). Unless a step ran into something: the polygon then lacks a wall, and
        the robot backs off, listens, and listens after every step until the map has it.
        """
        d = goal - self.pose[:2]
        dist = float(np.linalg.norm(d))
        if dist <= ARRIVED_M / 2:
            return None
        since = float(np.linalg.norm(goal - self.map.stops[-1][:2])) if self.map.stops else math.inf
        if self.driven_m - self.listened_m > TRANSIT_DETOUR * since + TRANSIT_SLACK_M:
            return None  # going round in circles (two ways round a wall, each step turning back): listen
        q = self._round_walls(goal)
        ways = [(u, dist) for u in self._ways(d, obstacles)]
        if q is not None:  # round a wall first, no farther than the way's turn
            gap = float(np.linalg.norm(q - self.pose[:2]))
            ways = [(u, gap) for u in self._open_ways([(q - self.pose[:2]) / gap])] + ways
        for u, limit in ways:
            s = min(self._reach(u, obstacles), limit)
            drift = self._drift_bound(self.driven_m - self.listened_m + s)[1]
            if drift > TRANSIT_DRIFT_M and self.driven_m > self.listened_m:
                return None
            if s >= min(0.2, dist):
                return self._move(float(u[0] * s), float(u[1] * s))
        return None

    def _ways(self, d: np.ndarray, walls: list[Wall]) -> list[np.ndarray]:
        """Which ways to try towards ``d``: straight, and on a floor plan whose straight way passes a contact
        no wall explains (an L's reflex corner, before its walls are heard), round it along the walls'
        directions first, the larger part of ``d`` first, backing off from the rest."""
        unit = d / max(float(np.linalg.norm(d)), 1e-9)
        if not self.plan:
            return [unit]
        here, near = self.pose[:2], clearance(self.cfg) + CONTACT_SLACK_M
        known = [st for sts in self.stands for st in sts]
        odd = [c for c in self.contacts if all(st.distance(c) > near for st in known)]
        length = float(np.linalg.norm(d))
        blocked = False
        for c in odd:
            t = float(np.clip((c - here) @ unit, 0.0, length))
            blocked |= float(np.linalg.norm(here + t * unit - c)) < near
        if not blocked:
            return self._open_ways([unit])
        out = []
        for w in walls:
            for tan in (np.array([-w.normal[1], w.normal[0]]), w.normal):
                along = float(unit @ tan)
                if abs(along) < 0.2:
                    continue
                rest = unit - along * tan
                v = np.sign(along) * tan - 0.5 * rest / max(float(np.linalg.norm(rest)), 1e-9)
                out.append((abs(along), v / float(np.linalg.norm(v))))
        out.sort(key=lambda p: -p[0])
        return self._open_ways([v for _, v in out] + [unit])

    def _round_walls(self, goal: np.ndarray) -> np.ndarray | None:
        """On a floor plan, where a wall stands across the straight way to ``goal``: the first point of the
        way round it (``planning.floorplan.route``). None if the straight way is clear or no way round is
        known."""
        if not self.plan:
            return None
        here, stands, c = self.pose[:2], [st for sts in self.stands for st in sts], self._clearance()
        d = goal - here
        dist = float(np.linalg.norm(d))
        if dist < 1e-6 or clear_run(here, d / dist, stands, c, dist) >= dist - 1e-6:
            return None
        q = route(here, goal, stands, c, np.asarray(self.visited))
        return None if q is None or float(np.linalg.norm(q - here)) < 1e-6 else q

    def _open_ways(self, ways: list[np.ndarray]) -> list[np.ndarray]:
        """The ways not within 60 degrees of one that ran into something from here: the map lacks what
        stopped it, and the same move would stop again (an L's reflex corner, before its walls are heard,
        stops every move towards the polygon's middle)."""
        here = self.pose[:2]
        stopped = [m for p, m in self.blocked if float(np.linalg.norm(p - here)) < ARRIVED_M]
        return [u for u in ways if all(float(u @ m) < 0.5 for m in stopped)]

    def _reach(self, u: np.ndarray, obstacles: list[Wall]) -> float:
        """How far along ``u`` the robot may go: on a floor plan, a confirmed wall bounds it where it stands
        only; this stop's candidates, as lines, each from the side it was heard from (the robot's: a start
        frame's wall faces its origin, and on a floor plan the robot may stand beyond that wall's line)."""
        if not self.plan:
            return reach(self.pose, u, obstacles, self.cfg, self._clearance())
        known = self.map.walls()
        here = self.pose[:2]
        lines = [
            w if float(w.signed_distance(here)[0]) <= 0 else Wall(w.angle_rad + math.pi, -w.offset_m)
            for w in obstacles
            if not any(w is k for k in known)
        ]
        c = self._clearance()
        run = clear_run(here, u, [st for sts in self.stands for st in sts], c, self.cfg.step_m)
        return min(run, reach(self.pose, u, lines, self.cfg, c))

    def _next_move(self, walls: list[Wall]) -> Action:
        heard = [t.wall for t in self.tracks]
        obstacles = self.map.walls() + walls
        poly = room_polygon(heard) if len(heard) >= 3 else None
        here = self.pose[:2]
        if self.goal is not None:
            goal = self.goal
        elif poly is not None:
            goal = poly.corners.mean(axis=0)
        elif heard:  # pushed away from the walls heard, nearest hardest: along a corridor, out of a corner
            push = -sum(w.normal / max(abs(float(w.signed_distance(here)[0])), 0.1) ** 2 for w in heard)
            goal = here + push / max(float(np.linalg.norm(push)), 1e-9)
        else:
            goal = here + self.rng.normal(size=2)
        a0 = self.rng.uniform(0, 2 * math.pi)
        goals = (self.corner_goal, self.reach_goal, self.gap_goal)
        listening: list[np.ndarray | None] = [g[1] for g in goals if g is not None]
        listening += [self.opening_goal, self.across_goal, self.ahead_goal]
        if self.goal is not None and any(self.goal is p for p in listening):  # a listening point: there, not past
            step = self._step_to(self.goal, obstacles)
            self.transit = (self.goal, obstacles) if step is not None and self.transits else None
            if step is not None:
                return step
        for p in self.map.stops[:-1]:  # and away from where it has already listened
            gap = here - p[:2]
            dist_p = float(np.linalg.norm(gap))
            if 1e-6 < dist_p < 0.6:
                goal = goal + 0.3 * gap / dist_p
        d = goal - here
        dist = float(np.linalg.norm(d))
        candidates = []
        if dist > 0.2:
            q = self._round_walls(goal)
            candidates += [d / dist] if q is None else [(q - here) / float(np.linalg.norm(q - here)), d / dist]
        candidates += [np.array([math.cos(a0 + k * math.pi / 4), math.sin(a0 + k * math.pi / 4)]) for k in range(8)]
        for u in self._open_ways(candidates):
            s = self._reach(u, obstacles)
            if s >= 0.2:
                return self._move(float(u[0] * s), float(u[1] * s))
        a = self.rng.uniform(0, 2 * math.pi)
        return self._move(0.1 * math.cos(a), 0.1 * math.sin(a))
