"""The planner service: runs missions through the driver services and serves the map.

Keys: ``roomhear/<robot>/planner/start`` (a MissionConfig -> ``{"mission_id"}``),
``roomhear/<robot>/planner/result`` (``{"mission_id"?}`` -> status and result),
``roomhear/<robot>/map`` (the current or last map, any time),
``roomhear/<robot>/planner/cancel`` (``{"mission_id"}``: end that mission, motors stopped, map kept),
``roomhear/<robot>/rearm`` (after an emergency stop: re-arm every driver and
resume), ``roomhear/<robot>/planner/safety`` (the robot's latch, a read),
publication ``roomhear/<robot>/planner/progress``, liveliness
``roomhear/<robot>/alive/planner``. ``start``, ``cancel`` and ``rearm`` are commands:
they act only on their exact key with a JSON object.

Faults (docs/reliability.md): a driver that dies or an emergency stop pauses
the mission (status ``paused``, with ``paused_reason``) and every motion is
stopped; it resumes when the driver is back or the robot is re-armed. A
planner that dies mid-mission finds the mission unfinished in its database
when it starts again, rebuilds the planner by replaying the logged
observations, and carries on from there, but only if it is the same mission on
the same robot: the same rig file, the same mission config, and a base whose
odometry frame is the one the mission began in (in simulation the frame names
the world's every option). Anything else marks it ``abandoned``, its map kept.

The emergency-stop latch is the robot's, kept in the database: a planner
restarted while latched comes up latched and sends the stop again, so that a
driver that started unlatched before it latches too.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import uuid
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict
from typing import Any

from roomhear_svc import transport
from roomhear_svc.config import MissionConfig
from roomhear_svc.contracts import keys
from roomhear_svc.contracts.messages import Ack, Cancel, Empty, Rearm, ResultRequest, SafetyState
from roomhear_svc.contracts.planner import MapSnapshot, MissionResult, Progress, ResultReply, StartReply
from roomhear_svc.contracts.status import MissionStatus
from roomhear_svc.estimation.array import DirectPath
from roomhear_svc.mapstore import ABANDONED, UnreadableJournal, open_store
from roomhear_svc.mission import Counters, MissionLog, map_snapshot, resumed_counters, run_mission
from roomhear_svc.planning.base import Planner
from roomhear_svc.proxies import ArmsProxy, AudioProxy, BaseProxy
from roomhear_svc.registry import make_planner
from roomhear_svc.statelock import StateLock, held_by_parent
from roomhear_svc.watch import DRIVERS, DriverWatch, MissionAborted, rearm_latest

log = logging.getLogger("roomhear.planner")

IDLE_MAP = MapSnapshot(status="idle", stops=0, measurements=0, walls=[], corners=[], dimensions=[], trajectory=[])


class PlannerService:
    def __init__(
        self,
        session: Any,
        robot: str,
        db_path: str,
        driver_timeout_s: float = 30.0,
        pause_timeout_s: float = 600.0,
        resume: bool = True,
        rig_id: str | None = None,
    ) -> None:
        """``rig_id``: the rig file's hash (``contracts.rig.rig_id``), part of every mission's identity."""
        self.s = session
        self.robot = robot
        self.rig_id = rig_id
        self.lease = uuid.uuid4().hex[:16]  # the audio device's, while this planner's missions measure
        self.store, damaged = open_store(db_path)
        if damaged is not None:
            # The latch was in the damaged file too: not knowing it, the robot starts latched (fail closed).
            log.error("%s; the emergency stop is latched until re-armed", damaged)
            self.store.set_latched(robot, True)
        self.timeout_s = driver_timeout_s
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._mission_id: str | None = None
        self._paused: str | None = None
        latest = self.store.latest()  # survives a restart
        self._snapshot: MapSnapshot | None = MapSnapshot.model_validate(latest) if latest else None
        self._map_json = (self._snapshot or IDLE_MAP).wire()
        latched = self.store.latched(robot)
        self._latch_writer = ThreadPoolExecutor(1, thread_name_prefix="latch")
        self._identity_checked = threading.Event()
        self._identity_checked.set()  # cleared while a resumed mission's identity is being checked
        self.watch = DriverWatch(
            session, robot, DRIVERS, self._on_pause, self._on_resume, pause_timeout_s, latched, self._keep_latch
        )
        self.svc = transport.Service(session, robot, "planner")
        self.progress = self.svc.publisher("progress")
        if resume:  # before the first answer: a restarted planner never says an unfinished mission is not running
            self._resume_unfinished()
        self.svc.serve("safety", self._safety)
        self.svc.serve("start", self._start, command=True)
        self.svc.serve("cancel", self._cancel, command=True)
        self.svc.serve("result", self._result)
        self.svc.serve("map", self._map, key_expr=keys.map_(robot))
        self.svc.serve("rearm", self._rearm, key_expr=keys.rearm(robot), command=True)
        self.svc.alive()
        if latched:  # drivers that started before this planner may not know: tell them again
            log.warning("the emergency stop is latched (from before this start)")
            transport.send_estop(session, robot)

    # --- queries -------------------------------------------------------------------
    def _start(self, payload: bytes) -> bytes:
        cfg = MissionConfig.model_validate_json(payload)
        make_planner(cfg)  # refuse an unknown planner now, not in the mission thread
        # A mission being resumed is checked first (its frame asked of the base): a start that comes
        # meanwhile waits for the verdict rather than being told "busy" by a mission about to be abandoned.
        self._identity_checked.wait(self.timeout_s)
        with self._lock:
            if self._thread is not None and self._thread.is_alive():
                raise transport.RemoteError("busy", f"mission {self._mission_id} is still running")
            mid = uuid.uuid4().hex[:12]
            self._mission_id = mid
            self.watch.cancelled.clear()  # a cancel names its mission: an old one's flag goes
            self._thread = threading.Thread(target=self._run, args=(mid, cfg), name=f"mission-{mid}", daemon=True)
            self._thread.start()
        return StartReply(mission_id=mid).model_dump_json().encode()

    def _cancel(self, payload: bytes) -> bytes:
        """End the mission the request names: motors stopped now, the mission thread told (it ends at
        its next wait, its result ``cancelled``, its map kept). Paused or running alike."""
        req = Cancel.model_validate_json(payload)
        with self._lock:
            running = self._thread is not None and self._thread.is_alive()
            if not running or self._mission_id != req.mission_id:
                now = f"mission {self._mission_id} is running" if running else "no mission is running"
                why = f"mission {req.mission_id} is not running ({now})"
                raise transport.RemoteError("not_running", why, "mission_id")
            self.watch.cancel()
        alive = self.watch.alive()
        for d in ("base", "arms"):  # stop now, not when the mission thread gets there
            if d in alive:
                with contextlib.suppress(Exception):
                    transport.call_model(self.s, transport.key(self.robot, d, "stop"), Empty(), Ack, 2.0)
        log.warning("mission %s cancelled", req.mission_id)
        return Ack().model_dump_json().encode()

    def _result(self, payload: bytes) -> bytes:
        req = ResultRequest.model_validate_json(payload) if payload else ResultRequest()
        # the latest: this planner's, else the database's (a restarted planner answers before it has
        # taken its unfinished mission up again)
        mid = req.mission_id or self._mission_id or self.store.latest_id()
        if not mid:
            raise transport.RemoteError("not_found", "no mission has run here", "mission_id")
        got = self.store.get(mid)
        with self._lock:
            starting = self._mission_id == mid and self._thread is not None and self._thread.is_alive()
        if got is None and starting:  # started, its first map not stored yet
            return ResultReply(mission_id=mid, status=MissionStatus.RUNNING, result=None).model_dump_json().encode()
        if got is None:
            raise transport.RemoteError("not_found", f"no mission {mid!r}", "mission_id")
        snap, result = got
        status = MissionStatus(snap["status"])
        with self._lock:
            live = self._snapshot
            ending = self._mission_id == mid and self._thread is not None and self._thread.is_alive()
        if ending:  # its thread runs: not over until map and result are stored, and a resumed one
            status = MissionStatus.RUNNING  # runs again, whatever ``interrupted`` its last stored map says
        paused = live is not None and live.mission_id == mid and live.status == MissionStatus.PAUSED
        if status == MissionStatus.RUNNING and paused:
            status = MissionStatus.PAUSED  # a pause is not stored: it ends when the fault does
        done = MissionResult.model_validate(result) if result is not None else None
        return ResultReply(mission_id=mid, status=status, result=done).model_dump_json(by_alias=True).encode()

    def _map(self, payload: bytes) -> bytes:
        """Any payload: reading moves nothing. ``{"mission_id"}``: that mission's stored map (an
        abandoned one's too); anything else, the current map, whose JSON is made once per change."""
        mid = _mission_id_of(payload)
        if mid is not None:
            got = self.store.get(mid)
            if got is None:
                raise transport.RemoteError("not_found", f"no mission {mid!r}", "mission_id")
            return MapSnapshot.model_validate(got[0]).wire()
        with self._lock:
            return self._map_json

    def _safety(self, payload: bytes) -> bytes:
        if payload:
            Empty.model_validate_json(payload)
        return SafetyState(estopped=self.watch.estopped, latch=self.watch.latch.seq).model_dump_json().encode()

    def _keep_latch(self, estopped: bool) -> None:
        """Persist the latch off Zenoh's callback thread (an fsync'd write), in the order of the changes."""
        self._latch_writer.submit(self.store.set_latched, self.robot, estopped)

    def _rearm(self, payload: bytes) -> bytes:
        """Re-arm every driver after the emergency stop the request names, then let a paused mission go on.

        Each driver is re-armed at its own latest stop (its ``safety`` read, then its ``rearm``): a stop
        that reaches a driver while it waits is refused there. One that reaches a driver between this
        check and that read is caught here instead: the robot's latch is released only if no stop came
        meanwhile, and if one did, the stop is sent again, so every driver latches once more."""
        req = Rearm.model_validate_json(payload)
        if (refused := self.watch.latch.stale(req.latch)) is not None:
            raise refused
        for d in DRIVERS:
            rearm_latest(self.s, keys.verb(self.robot, d, "safety"), keys.verb(self.robot, d, "rearm"), self.timeout_s)
        if (refused := self.watch.rearmed(req.latch)) is not None:
            transport.send_estop(self.s, self.robot)  # the later stop stands for every driver
            raise refused
        return Ack().model_dump_json().encode()

    # --- pausing: a driver lost, an emergency stop -----------------------------------
    def _on_pause(self, why: str) -> None:
        log.warning("paused: %s", why)
        alive = self.watch.alive()
        for d in ("base", "arms"):  # stop all motion that can still be stopped
            if d in alive:
                with contextlib.suppress(Exception):
                    transport.call_model(self.s, transport.key(self.robot, d, "stop"), Empty(), Ack, 2.0)
        with self._lock:
            self._paused = why
            snap = self._snapshot
        if snap is not None and snap.status == MissionStatus.RUNNING:
            self._publish(snap)

    def _on_resume(self) -> None:
        log.info("resumed")
        with self._lock:
            self._paused = None
            snap = self._snapshot
        if snap is not None:
            self._publish(snap)

    # --- the mission thread ---------------------------------------------------------
    def _resume_unfinished(self) -> None:
        try:
            got = self.store.unfinished()
        except UnreadableJournal as exc:
            self._abandon(exc.mission_id, exc.why)
            return
        if got is None:
            return
        mid, cfg_json, state, observations = got
        why = self._not_the_same(mid, cfg_json)
        if why is not None:
            self._abandon(mid, why)
            return
        try:
            cfg = MissionConfig.model_validate(cfg_json)
            past = MissionLog()
            if state is not None:
                n = int(state["observations"])
                past = MissionLog(
                    observations=observations[:n],
                    trajectory=state["trajectory"],
                    counters=resumed_counters(state["counters"], self.store.ledger(mid)),
                    c_seen=[DirectPath(*row) for row in state["c_seen"]],
                    move_from=state["move_from"],
                )
        except (ValueError, KeyError, TypeError) as exc:  # JSON, but not what this version wrote
            self._abandon(mid, f"its stored config or state is not readable here ({type(exc).__name__}: {exc})")
            return
        log.info("resuming mission %s after %d observations", mid, len(past.observations))
        self._identity_checked.clear()
        with self._lock:
            self._mission_id = mid
            self.watch.cancelled.clear()
            self._thread = threading.Thread(target=self._run, args=(mid, cfg, past), name=f"mission-{mid}", daemon=True)
            self._thread.start()

    def _not_the_same(self, mid: str, cfg_json: dict[str, Any]) -> str | None:
        """Why an unfinished mission is not this robot's to resume (None: it is), before any driver is asked."""
        ident = self.store.identity(mid)
        if ident is None:
            return "it recorded no identity (rig, odometry frame) to check against"
        if ident.get("rig") != self.rig_id:
            return "the rig file has changed since it started"
        try:
            same = MissionConfig.model_validate(cfg_json).model_dump(mode="json") == cfg_json
        except ValueError:
            same = False
        if not same:
            return "its mission config reads differently in this version"
        return None

    def _abandon(self, mid: str, why: str) -> None:
        got = self.store.get(mid)
        last = MapSnapshot.model_validate(got[0]) if got else IDLE_MAP.model_copy(update={"mission_id": mid})
        snap = last.model_copy(update={"status": ABANDONED, "error": f"abandoned: {why}"})
        self.store.save(mid, snap.stored())
        log.warning("mission %s abandoned, not resumed: %s", mid, why)
        self._publish(snap)

    def _run(self, mid: str, cfg: MissionConfig, past: MissionLog | None = None) -> None:
        with self._lock:
            self._paused = None
        planner = make_planner(cfg)
        base = BaseProxy(self.s, self.robot, self.timeout_s, self.watch)
        arms = ArmsProxy(self.s, self.robot, self.timeout_s, self.watch)
        audio = AudioProxy(self.s, self.robot, self.timeout_s, self.watch)
        audio.lease = self.lease
        if (resumed := past is not None) is False:
            first = map_snapshot(planner, [], Counters(), mid)
            self.store.begin(mid, cfg.model_dump(mode="json"), first.stored(), {"rig": self.rig_id, "frame": None})
            self._publish(first)

        def state_of(lg: MissionLog) -> dict[str, Any]:
            return {
                "observations": len(lg.observations),
                "trajectory": lg.trajectory,
                "counters": asdict(lg.counters),
                "c_seen": lg.c_seen,
                "move_from": lg.move_from,
            }

        def journal(lg: MissionLog) -> None:  # a move about to start: where from
            self.store.save(mid, None, state=state_of(lg))

        def observe(p: Planner, lg: MissionLog) -> None:  # the map, its state and what made it, at once
            snap = map_snapshot(p, lg.trajectory, lg.counters, mid, lg.observations)
            new = (len(lg.observations) - 1, lg.observations[-1])
            self.store.save(mid, snap.stored(), state=state_of(lg), observation=new)
            self._publish(snap)

        journey = past or MissionLog()
        try:
            try:
                frame = base.odometry_frame()  # the frame the map is in: a resumed mission must find it again
                if not resumed:
                    self.store.set_identity(mid, {"rig": self.rig_id, "frame": frame})
                elif (self.store.identity(mid) or {}).get("frame") != frame:
                    why = (
                        "the base's odometry restarted (another frame: a new world, or a new base driver): "
                        "where the robot stands in the mission's map is not known, so it is not resumed; "
                        "start a new mission"
                    )
                    self._abandon(mid, why)
                    with self._lock:
                        self._thread = None  # over: a start may come now
                    return
            finally:
                self._identity_checked.set()
            result = run_mission(
                base,
                arms,
                audio,
                cfg,
                planner=planner,
                observer=observe,
                log=journey,
                journal=journal,
                ledger=lambda k: self.store.set_ledger(mid, asdict(k)),
                cancel=self.watch.cancelled,
            )
            result["mission_id"] = mid
            done = Counters(measurements=result["measurements"], rig_time_s=result["rig_time_s"])
            status = MissionStatus.ended(result["success"])
            snap = map_snapshot(planner, result["trajectory"], done, mid, status=status)
            snap = snap.model_copy(update={"height_m": result["height_m"]})
            self.store.save(mid, snap.stored(), result)
        except MissionAborted as exc:
            if not self.watch.closed:
                self._fail(mid, planner, exc)
                return
            last = self._snapshot or IDLE_MAP.model_copy(update={"mission_id": mid})
            snap = last.model_copy(update={"status": MissionStatus.INTERRUPTED})  # resumed when it starts again
            self.store.save(mid, snap.stored())
            log.info("mission %s interrupted; it resumes when the planner starts", mid)
        except Exception as exc:  # a driver fault ends the mission; the map so far is kept
            log.exception("mission %s failed", mid)
            self._fail(mid, planner, exc)
            return
        self._publish(snap)

    def _fail(self, mid: str, planner: Planner, exc: Exception) -> None:
        with self._lock:
            old = self._snapshot
        snap = map_snapshot(planner, [], Counters(), mid, status=MissionStatus.FAILED).model_copy(
            update={
                "error": f"{type(exc).__name__}: {exc}",
                "trajectory": old.trajectory if old is not None else [],
                "measurements": old.measurements if old is not None else 0,
            }
        )
        self.store.save(mid, snap.stored())
        self._publish(snap)

    def _publish(self, snap: MapSnapshot) -> None:
        with self._lock:
            if self._paused and snap.status == MissionStatus.RUNNING:
                snap = snap.model_copy(update={"status": MissionStatus.PAUSED, "paused_reason": self._paused})
            else:
                back = {"status": MissionStatus.RUNNING} if snap.status == MissionStatus.PAUSED else {}
                snap = snap.model_copy(update={"paused_reason": None, **back})
            self._snapshot = snap
            self._map_json = snap.wire()
        news = Progress(
            mission_id=snap.mission_id,
            status=snap.status,
            stops=snap.stops,
            measurements=snap.measurements,
            walls=len(snap.walls),
            rig_time_s=snap.rig_time_s,
            paused_reason=snap.paused_reason,
        )
        self.progress.put(news.model_dump_json().encode())

    def wait(self, timeout_s: float | None = None) -> None:
        t = self._thread
        if t is not None:
            t.join(timeout_s)

    def close(self) -> None:
        self.watch.close()
        self.wait(10.0)
        self.svc.close()
        self._latch_writer.shutdown(wait=True)
        self.store.close()


def _mission_id_of(payload: bytes) -> str | None:
    """The ``mission_id`` a read names, if its payload is a JSON object that names one."""
    try:
        obj = transport.loads(payload) if payload else None
    except ValueError:
        return None
    if not isinstance(obj, dict) or obj.get("mission_id") is None:
        return None
    return ResultRequest.model_validate(obj).mission_id


def main(argv: list[str] | None = None) -> int:
    """``roomhear planner --rig RIG.toml [--connect EP] [--db FILE]``."""
    import argparse
    import signal

    from roomhear_svc.contracts.rig import load_rig, planner_db, rig_id

    ap = argparse.ArgumentParser(prog="roomhear planner")
    ap.add_argument("--rig", required=True)
    ap.add_argument("--connect", action="append")
    ap.add_argument("--db", help="map database (default: the rig file's planner.db, else the robot's state folder)")
    args = ap.parse_args(argv)
    rig = load_rig(args.rig)
    db = planner_db(rig, args.db)
    # Under ``roomhear up`` the lock is up's; on its own (systemd), the planner takes it.
    lock = StateLock(db, ", ".join(args.connect or rig.zenoh.connect)) if not held_by_parent(db) else None
    if lock is not None:
        lock.acquire()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    z = rig.zenoh
    tls = transport.Tls.of(z.tls_dir, "planner")
    cfg = transport.config(z.mode, args.connect or z.connect, z.listen, z.config_file, wait=True, tls=tls)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    with transport.session(cfg) as s:
        p = rig.planner
        svc = PlannerService(s, rig.robot, db, p.driver_timeout_s, p.pause_timeout_s, p.resume, rig_id(rig))
        stop.wait()
        svc.close()
    if lock is not None:
        lock.close()
    return 0
