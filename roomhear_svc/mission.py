"""The mission loop: ask the planner, command the drivers, feed back what happened.

It only talks to the Protocols of ``roomhear_svc.contracts``, so the same loop
runs on in-process backends and on Zenoh proxies of driver services.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from roomhear_svc.config import MissionConfig
from roomhear_svc.contracts.messages import (
    EXTENSION_MIN_M,
    MAX_STEP_M,
    ArmsSet,
    BaseMove,
    Measurement,
    MeasureRequest,
    Pose2D,
    finish_move,
)
from roomhear_svc.contracts.planner import Cluster, Confirmation, MapSnapshot, MapWall, MissionResult, Reflector
from roomhear_svc.contracts.protocols import Arms, Audio, Base
from roomhear_svc.contracts.status import CANCELLED_REASON, MissionCancelled, MissionStatus
from roomhear_svc.estimation import noise, transducer
from roomhear_svc.estimation.array import DirectPath, array_fit, direct_paths, speed_of_sound
from roomhear_svc.estimation.images import TrilaterationParams
from roomhear_svc.estimation.stop import ConfigCandidates, StopParams, analyse, configuration, pooled_vertical
from roomhear_svc.estimation.transducer import Transducer
from roomhear_svc.evaluation import errors
from roomhear_svc.geometry import unrotate
from roomhear_svc.planning.base import Finish, Move, MoveResult, Planner, Scan, ScanResult
from roomhear_svc.planning.reflectors import reflector_dict
from roomhear_svc.planning.verify import open_evidence
from roomhear_svc.registry import make_planner

LEARN_CHANNELS = 16  # direct paths the rig's transducers are learnt from (then fixed)
NOISY_PREFILTER_M = 0.01  # trilateration pre-checks once sweeps need averaging (see TrilaterationParams)


@dataclass
class Counters:
    measurements: int = 0  # sweeps the map is built from
    path_length_m: float = 0.0
    rig_time_s: float = 0.0  # every sweep and motion the rig made, repeats included
    contacts: int = 0
    repeated_sweeps: int = 0  # sweeps played again after a restart of the planner (lost with it)


def resumed_counters(state: dict[str, Any], ledger: dict[str, Any] | None) -> Counters:
    """A resumed mission's counters: those of its last observation (its state), plus what the rig did
    after it and the restart lost (its ledger, written after every sweep): those sweeps are played
    again, so they count as repeated, and their rig time was spent."""
    k = Counters(**state)
    if ledger is not None:
        lost = Counters(**ledger)
        k.repeated_sweeps += max(0, lost.measurements - k.measurements)
        k.rig_time_s += max(0.0, lost.rig_time_s - k.rig_time_s)
    return k


@dataclass(frozen=True)
class Acquired:
    """One arm setting's RIRs (averaged over ``want`` sweeps) and its first measurement's metadata."""

    rirs: np.ndarray
    first: Measurement
    want: int


@dataclass
class MissionLog:
    """Everything a mission has done, enough to rebuild it after a restart of the planner.

    The planners are deterministic functions of their observations, so
    replaying ``observations`` gives back the same planner and its next
    action. ``move_from`` is the odometry a move in progress started from (a
    relative move cut by a restart is finished, not repeated).
    """

    observations: list[Any] = field(default_factory=list)
    trajectory: list[list[float]] = field(default_factory=list)
    counters: Counters = field(default_factory=Counters)
    c_seen: list[DirectPath] = field(default_factory=list)  # every direct path heard: c and the mounting
    move_from: list[float] | None = None


class Acquirer:
    """One arm setting at a time: set the arms, measure, and average while the noise asks for it.

    It keeps what carries from one setting to the next: where the arms are (the rig time of the
    next move), the noise level last heard (how many sweeps the next one needs) and the extension
    the scan under way uses (shortened where the arms would touch a wall).
    """

    def __init__(
        self, arms: Arms, audio: Audio, cfg: MissionConfig, k: Counters, spent: Callable[[Counters], None] | None = None
    ) -> None:
        """``spent(k)``: told the counters after every arm setting measured (the planner service's ledger)."""
        self.arms, self.audio, self.cfg, self.k, self.spent = arms, audio, cfg, k, spent
        st = arms.state()
        self.rot, self.ext = st.rotation_rad, max(st.extensions_m)
        self.level: float | None = None  # the noise level last measured (dB re the source at 1 m)
        # the rig's transducers once learnt (ScanPipeline): the noise is what the echoes stand in after
        # they are divided out, which lifts it where the pulse is weak (its band edges, its notches)
        self.transducer: Transducer | None = None
        self.used = 0.0  # the extension of the scan under way

    def draw_in(self, extension_m: float) -> None:
        """Arms in to ``extension_m`` (where they are longer) before the base drives nearer a wall than they
        reach out; the base stops at contact if they do not go (the simulator and a rig alike)."""
        if self.ext <= extension_m + 1e-9:
            return
        state = self.arms.set(ArmsSet(rotation_rad=self.rot, extensions_m=[extension_m] * 4))
        if state.ok:
            self.k.rig_time_s += self.cfg.rig_time.arms(0.0, max(state.extensions_m) - self.ext)
            self.ext = max(state.extensions_m)

    def acquire(
        self, r: float, c_m_s: float, started: Callable[[], None], extension_m: float | None = None
    ) -> Acquired | None:
        """The arms at rotation ``r`` (and ``extension_m``, else the scan's), measured; None if they cannot go."""
        arms, cfg, k, rig = self.arms, self.cfg, self.k, self.cfg.rig_time
        state = arms.set(ArmsSet(rotation_rad=r, extensions_m=[self.used if extension_m is None else extension_m] * 4))
        while extension_m is None and not state.ok and self.used > EXTENSION_MIN_M + 1e-9:  # too close to a wall
            self.used = max(EXTENSION_MIN_M, round(self.used - 0.1, 3))
            state = arms.set(ArmsSet(rotation_rad=r, extensions_m=[self.used] * 4))
        if not state.ok:
            return None
        k.rig_time_s += rig.arms(state.rotation_rad - self.rot, max(state.extensions_m) - self.ext)
        self.rot, self.ext = state.rotation_rad, max(state.extensions_m)
        req = MeasureRequest(rir_length_s=cfg.rir_length_s, mics_m=state.mic_positions())
        meas = self.audio.measure(req, started)
        k.measurements += 1
        k.rig_time_s += rig.measurement()
        rirs = meas.rirs
        if self.transducer is None:
            heard = noise.level_db(rirs, meas.mics_m, meas.fs_hz, meas.t0_s, c_m_s)
        else:
            eq, t0 = self.transducer.equalise(rirs), meas.t0_s + self.transducer.offset_s
            heard = noise.level_db(eq, meas.mics_m, meas.fs_hz, t0, c_m_s)
        self.level = heard if heard is not None else self.level
        want = noise.repeats(self.level, cfg.min_level_db, cfg.max_repeats)
        if want > 1:  # the rest in one request: the device plays them in place and averages
            more = self.audio.measure(req.model_copy(update={"averages": want - 1}))
            rirs = (rirs + more.averages * more.rirs) / (1 + more.averages)  # the noise falls as 1/sqrt(n)
            k.measurements += more.averages
            for _ in range(more.averages):  # added one sweep at a time, as the rest of the rig time is
                k.rig_time_s += rig.measurement()
        if self.spent is not None:
            self.spent(k)
        return Acquired(rirs, meas, want)


class ScanPipeline:
    """Scans, the next arm setting acquired while the last one's echoes are analysed.

    On a rig the arms turn and the sweep plays meanwhile; over services the audio driver computes
    in its own process. The next acquisition starts after the direct paths have updated c, so every
    step sees what the one-at-a-time order would have shown it. The two executors live as long as
    the mission.
    ``prm`` carries the stop parameters as the direct paths refine them (c, the prefilter).
    """

    def __init__(self, acq: Acquirer, cfg: MissionConfig, c_seen: list[DirectPath]) -> None:
        self.acq, self.cfg, self.c_seen = acq, cfg, c_seen
        self.prm = StopParams(c_m_s=speed_of_sound(c_seen) or cfg.c_m_s, max_peaks=cfg.peaks, **cfg.stop_params)
        self.transducer: Transducer | None = None  # the rig's, learnt from the mission's first direct paths
        self._direct: list[tuple[np.ndarray, float]] = []  # (a channel's RIR, its direct path's time) learnt from

    def _before_floor(self, mics: np.ndarray) -> float:
        """How long after the direct path the floor's echo comes at these arms, less a margin (the
        rig's nominal array height): at one extension it comes at one delay on every channel, and
        the pulse's window must end before it. The flat world has no floor: the longest window."""
        if self.cfg.space != "3d":
            return transducer.POST_S
        e = float(np.min(np.linalg.norm(mics, axis=1)))
        extra = math.hypot(e, 2 * self.cfg.mic_height_m) - e
        return max(2e-4, 0.8 * extra / self.cfg.c_m_s)

    def _equalised(self, got: Acquired) -> tuple[np.ndarray, float]:
        """``got``'s RIRs with the rig's transducers divided out, and their sample 0's time after the
        emission. The transducers are learnt from the direct paths of the mission's first
        ``LEARN_CHANNELS`` channels (every sweep records one; the first is the calibration sweep at
        the shortest extension, where c matters least), then fixed: the later direct paths, timed by
        the same pulse, still measure c."""
        m0 = got.first
        if len(self._direct) < LEARN_CHANNELS:
            d = np.linalg.norm(np.asarray(m0.mics_m), axis=1) / self.cfg.c_m_s - m0.t0_s
            self._direct += [(got.rirs[m], float(d[m])) for m in range(got.rirs.shape[0])]
            n = min(h.size for h, _ in self._direct)
            learnt = transducer.learn(
                np.array([h[:n] for h, _ in self._direct]),
                np.array([e for _, e in self._direct]),
                m0.fs_hz,
                self._before_floor(np.asarray(m0.mics_m)),
            )
            self.transducer = learnt if learnt is not None and learnt.needed else None
            self.acq.transducer = self.transducer
            self.prm = replace(self.prm, sidelobes=self.transducer.sidelobes() if self.transducer else None)
        if self.transducer is None:
            return got.rirs, m0.t0_s
        return self.transducer.equalise(got.rirs), m0.t0_s + self.transducer.offset_s

    def __enter__(self) -> ScanPipeline:
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="acquire")
        self.ana = ThreadPoolExecutor(1, thread_name_prefix="analyse")
        return self

    def __exit__(self, *exc: object) -> None:
        self.pool.shutdown()
        self.ana.shutdown()

    def _start(self, r: float, c_m_s: float) -> Future[Acquired | None]:
        """Acquire at ``r`` in the worker; return once its sweep is under way (or it failed).

        The analysis must not start earlier: numpy releases and retakes the GIL every few
        microseconds, and each release restarts a waiting thread's timed wait, so a command sent
        or answered while the analysis runs would get the GIL only after it. Started once the
        request is out, the analysis overlaps the sweep alone.
        """
        going = threading.Event()
        fut = self.pool.submit(self.acq.acquire, r, c_m_s, going.set)
        fut.add_done_callback(lambda _: going.set())
        going.wait()
        return fut

    def _calibrate(self, r: float) -> None:
        """Direct paths at the shortest extension: with the arms at one length, c and the microphones'
        offsets along their arms are the same unknown (a mean 0.3 mm is 0.06 % of c)."""
        cal = self.acq.acquire(r, self.prm.c_m_s, lambda: None, EXTENSION_MIN_M)
        if cal is not None:
            m0 = cal.first
            rirs, t0 = self._equalised(cal)
            self.c_seen.extend(direct_paths(rirs, m0.mics_m, m0.fs_hz, t0, self.cfg.c_m_s))

    def scan(self, action: Scan, base: Base) -> ScanResult:
        cfg = self.cfg
        self.acq.used = action.extension_m
        todo = list(action.rotations_rad)
        if cfg.measures_c and not self.c_seen and todo:
            self._calibrate(todo[0])
        analysed: list[Future[ConfigCandidates]] = []
        averaged = False
        pending = self._start(todo[0], self.prm.c_m_s) if todo else None
        for i in range(len(todo)):
            assert pending is not None
            got = pending.result()
            if got is not None:
                averaged = averaged or got.want > 1
                pre = NOISY_PREFILTER_M if got.want > 1 else None
                self.prm = replace(self.prm, trilateration=TrilaterationParams(prefilter_tol_m=pre))
                m0 = got.first
                mics = m0.mics_m
                rirs, t0 = self._equalised(got)
                if cfg.measures_c:
                    self.c_seen.extend(direct_paths(rirs, m0.mics_m, m0.fs_hz, t0, cfg.c_m_s))
                    fit = array_fit(self.c_seen)
                    if fit is not None:
                        self.prm = replace(self.prm, c_m_s=fit.c_m_s)
                        mics = fit.corrected(mics)
                        t0 -= fit.latency_s  # the echoes' times, as the direct paths': less the rig's latency
            pending = self._start(todo[i + 1], self.prm.c_m_s) if i + 1 < len(todo) else None
            if got is not None:
                analysed.append(self.ana.submit(configuration, rirs, mics, m0.fs_hz, self.prm, t0))
        configs = [f.result() for f in analysed]
        return ScanResult(base.pose().as_array(), self.acq.used, analyse(configs, self.prm), averaged)


def drive(
    base: Base, action: Move, log: MissionLog, cfg: MissionConfig, journal: Callable[[MissionLog], None] | None
) -> MoveResult:
    """The move, in the robot frame, journaled before it starts; a move a restart cut is finished, not repeated."""
    k = log.counters
    now = base.pose()
    resumed = log.move_from is not None
    pose = np.asarray(log.move_from) if resumed else now.as_array()
    dx, dy = unrotate(action.dx_m, action.dy_m, pose[2])  # into the robot frame
    shrink = min(1.0, (MAX_STEP_M - 1e-9) / max(math.hypot(dx, dy), 1e-12))  # rounding must not refuse it
    dx, dy = dx * shrink, dy * shrink
    face = math.atan2(dy, dx) if math.hypot(dx, dy) > 0 else 0.0
    cmd = BaseMove(dx_m=dx, dy_m=dy, dtheta_rad=face if action.face else 0.0)
    log.move_from = pose.tolist()
    if journal:
        journal(log)
    res = base.move(cmd) if not resumed else finish_move(base.move, Pose2D.of(pose), cmd, now)
    k.path_length_m += res.travelled_m
    k.contacts += int(res.contact)
    back = 0.0 if res.contact else abs(cmd.dtheta_rad - face)  # a contact leaves the base facing its way
    k.rig_time_s += cfg.rig_time.base(res.travelled_m, abs(face) + back)
    new_pose = res.odometry.as_array()
    log.trajectory.append(new_pose.tolist())
    log.move_from = None
    return MoveResult(new_pose, res.travelled_m, res.contact)


def stop_line(planner: Planner, obs: ScanResult, k: Counters) -> str:
    """The progress line of a scan the planner has taken in: a line saying stop n means a result written
    from then on, a cancelled one too, holds n stops (it was printed before, and a Ctrl-C between the two
    wrote one stop fewer than the line had said)."""
    m, pose = planner.map, obs.pose
    return (
        f"stop {len(m.stops):4d}  pose ({pose[0]:+.2f}, {pose[1]:+.2f}) m  ext {obs.extension_m:.2f} m  "
        f"clusters {len(obs.analysis.clusters):3d}  walls {len(m.confirmed)}  sweeps {k.measurements}"
    )


def run_mission(
    base: Base,
    arms: Arms,
    audio: Audio,
    cfg: MissionConfig,
    truth: Any = None,
    progress: Callable[[str], None] | None = None,
    planner: Planner | None = None,
    observer: Callable[[Planner, MissionLog], None] | None = None,
    log: MissionLog | None = None,
    journal: Callable[[MissionLog], None] | None = None,
    ledger: Callable[[Counters], None] | None = None,
    cancel: threading.Event | None = None,
) -> dict[str, Any]:
    """Run a mission to its end and return the ``roomhear.mission/2`` result.

    ``truth``: the simulator's ``truth()`` dict (``corners_start_frame``, ``start_pose``), only
    used to report errors; the planner never sees it. ``observer`` is called after every
    observation, with the log that now ends with it (the planner service persists and
    publishes the map there). ``log``: a mission to resume (replayed into a fresh
    planner); ``journal`` is called with the log before every move (the move's origin is
    in it), for persisting it; ``ledger`` with the counters after every arm setting measured.
    ``cancel``: set, the mission ends before its next step (``MissionCancelled`` from a driver call
    ends it at once); Ctrl-C ends it too. A cancelled mission stops its motors and returns what it
    has, ``success: false``, ``reason: cancelled``.
    """
    t_start = time.process_time()
    planner = planner or make_planner(cfg)
    log = log or MissionLog()
    acquirer = Acquirer(arms, audio, cfg, log.counters, ledger)
    if not log.trajectory:
        log.trajectory.append(base.pose().as_array().tolist())
    action = planner.start()
    for past in log.observations:  # a resumed mission: the planner as it was
        action = planner.observe(past)
    with ScanPipeline(acquirer, cfg, log.c_seen) as scans:
        try:
            while not isinstance(action, Finish):  # ask the planner, command the drivers, feed back
                if cancel is not None and cancel.is_set():
                    raise MissionCancelled(CANCELLED_REASON)
                obs: ScanResult | MoveResult
                if isinstance(action, Scan):
                    obs = scans.scan(action, base)
                else:
                    assert isinstance(action, Move)
                    if action.arms_m is not None:
                        acquirer.draw_in(action.arms_m)
                    obs = drive(base, action, log, cfg, journal)
                action = planner.observe(obs)
                log.observations.append(obs)
                if progress and isinstance(obs, ScanResult):
                    progress(stop_line(planner, obs, log.counters))
                if observer:
                    observer(planner, log)
        except (MissionCancelled, KeyboardInterrupt):
            halt(base, arms)
            action = Finish(False, CANCELLED_REASON)
    elapsed = time.process_time() - t_start
    return build_result(
        planner, cfg, action, log.counters, log.trajectory, elapsed, truth, log.observations, scans.prm.c_m_s
    )


def halt(base: Base, arms: Arms) -> None:
    """Stop every motion, best effort: a cancelled mission leaves nothing moving (a driver that is
    gone, or already told by the planner service, does not keep the mission from ending)."""
    for device in (base, arms):
        with contextlib.suppress(Exception):  # best effort, each device on its own
            device.stop()


def vertical_estimate(observations: list[Any], cfg: MissionConfig | None = None) -> dict[str, float | None]:
    """The floor and the ceiling over the whole mission, from every scan's candidates pooled.

    ``height_m`` and ``mic_height_m`` (the array's height above the floor, a check of the rig's
    value) and the scatter of the candidates behind them; all None where they were not both heard
    (the flat world).
    """
    scans = [o.analysis for o in observations if isinstance(o, ScanResult)]
    prm = StopParams(**(cfg or MissionConfig()).stop_params)
    v = pooled_vertical(scans, prm) if any(s.heights is not None for s in scans) else None
    if v is None or v.ambiguous:
        return dict.fromkeys(("height_m", "mic_height_m", "height_spread_m"))
    return {"height_m": v.height_m, "mic_height_m": v.floor_m, "height_spread_m": v.spread_m}


def map_walls(planner: Planner) -> list[MapWall]:
    return [
        MapWall(**c.wall.to_dict(), confirmations=[Confirmation(stop=s, **w.to_dict()) for s, w in c.views])
        for c in planner.map.confirmed
    ]


def build_result(
    planner: Planner,
    cfg: MissionConfig,
    end: Finish,
    k: Counters,
    trajectory: list[list[float]],
    compute_s: float,
    truth: Any,
    observations: list[Any] | None = None,
    c_m_s: float | None = None,
) -> dict[str, Any]:
    """The mission's result (``contracts.planner.MissionResult``), as the JSON object it is on the wire."""
    m = planner.map
    poly = m.polygon
    unshown, unheard = open_evidence(m, max(cfg.extensions_m))
    out = MissionResult(
        success=end.success,
        reason=end.reason,
        verified=end.success and cfg.closure == "walls" and not unshown and not unheard,
        unshown_corners=unshown,
        unheard_stretches=unheard,
        planner=cfg.planner,
        seed=cfg.seed,
        stops=len(m.stops),
        verification_stops=m.verification_stops,
        measurements=k.measurements,
        path_length_m=k.path_length_m,
        contacts=k.contacts,
        rig_time_s=k.rig_time_s,
        repeated_sweeps=k.repeated_sweeps,
        compute_time_s=compute_s,
        corners=poly.corners.tolist() if poly is not None else [],
        dimensions=poly.sides.tolist() if poly is not None else [],
        area_m2=poly.area if poly is not None else None,
        **vertical_estimate(observations or [], cfg),
        walls=map_walls(planner),
        reflectors=[
            Reflector(**reflector_dict(r.wall, m.examined, (math.radians(cfg.angle_tol_deg), cfg.offset_tol_m)))
            for r in m.reflectors
        ],
        trajectory=trajectory,
        stop_poses=[p.tolist() for p in m.stops],
        clusters=[Cluster(stop=s, position=p.tolist(), support=n) for s, p, n in m.clusters],
        config=cfg.model_dump(mode="json"),
        c_m_s=c_m_s,
    ).model_dump(mode="json", by_alias=True)
    return add_truth(out, truth) if truth is not None else out


def add_truth(result: dict[str, Any], truth: dict[str, Any]) -> dict[str, Any]:
    """Attach the simulator's truth and the errors against it to a result (reports only)."""
    corners = np.asarray(truth["corners_start_frame"], dtype=float)
    heights = {k: truth.get(k) for k in ("height_m", "mic_height_m")}
    errs = errors(np.asarray(result["corners"]) if result["corners"] else None, corners)
    for k, name in (("height_m", "height_cm"), ("mic_height_m", "mic_height_cm")):
        got, true = result.get(k), heights[k]
        errs[name] = abs(got - true) * 100 if got is not None and true is not None else None
    the_truth = {"corners": corners.tolist(), "start": list(truth["start_pose"]), **heights}
    return MissionResult.model_validate({**result, "truth": the_truth, "errors": errs}).model_dump(
        mode="json", by_alias=True
    )


def map_snapshot(
    planner: Planner,
    trajectory: list[list[float]],
    k: Counters,
    mission_id: str,
    observations: list[Any] | None = None,
    status: MissionStatus = MissionStatus.RUNNING,
) -> MapSnapshot:
    """The map as ``roomhear/<robot>/map`` answers it."""
    poly = planner.map.polygon
    return MapSnapshot(
        height_m=vertical_estimate(observations or [])["height_m"],
        mission_id=mission_id,
        status=status,
        stops=len(planner.map.stops),
        measurements=k.measurements,
        rig_time_s=k.rig_time_s,
        walls=map_walls(planner),
        corners=poly.corners.tolist() if poly is not None else [],
        dimensions=poly.sides.tolist() if poly is not None else [],
        trajectory=[list(p) for p in trajectory],
        stop_poses=[p.tolist() for p in planner.map.stops],
        images=[p.tolist() for _, p, _ in planner.map.clusters],
    )
