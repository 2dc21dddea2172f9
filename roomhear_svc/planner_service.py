"""The planner service: runs missions through the driver services and serves the map.

Keys: ``roomhear/<robot>/planner/start`` (a MissionConfig -> ``{"mission_id"}``),
``roomhear/<robot>/planner/result`` (``{"mission_id"?}`` -> status and result),
``roomhear/<robot>/map`` (the current or last map, any time), publication
``roomhear/<robot>/planner/progress``, liveliness ``roomhear/<robot>/alive/planner``.
"""

from __future__ import annotations

import json
import threading
import traceback
import uuid
from typing import Any

from roomhear_svc import transport
from roomhear_svc.config import MissionConfig
from roomhear_svc.mapstore import MapStore
from roomhear_svc.mission import Counters, map_snapshot, run_mission
from roomhear_svc.planning.base import Planner, make_planner
from roomhear_svc.proxies import ArmsProxy, AudioProxy, BaseProxy


class PlannerService:
    def __init__(self, session: Any, robot: str, db_path: str, driver_timeout_s: float = 30.0) -> None:
        self.s = session
        self.robot = robot
        self.store = MapStore(db_path)
        self.timeout_s = driver_timeout_s
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._mission_id: str | None = None
        self._snapshot: dict[str, Any] | None = self.store.latest()  # survives a restart
        self.svc = transport.Service(session, robot, "planner")
        self.svc.serve("start", self._start)
        self.svc.serve("result", self._result)
        self.svc.serve("map", self._map, key_expr=f"roomhear/{robot}/map")
        self.progress = self.svc.publisher("progress")
        self.svc.alive()

    # --- queries -------------------------------------------------------------------
    def _start(self, payload: bytes) -> bytes:
        cfg = MissionConfig.model_validate_json(payload or b"{}")
        make_planner(cfg)  # refuse an unknown planner now, not in the mission thread
        with self._lock:
            if self._thread is not None and self._thread.is_alive():
                raise transport.RemoteError("busy", f"mission {self._mission_id} is still running")
            mid = uuid.uuid4().hex[:12]
            self._mission_id = mid
            self._thread = threading.Thread(target=self._run, args=(mid, cfg), name=f"mission-{mid}", daemon=True)
            self._thread.start()
        return json.dumps({"mission_id": mid}).encode()

    def _result(self, payload: bytes) -> bytes:
        req = json.loads(payload) if payload else {}
        mid = req.get("mission_id") or self._mission_id
        if not mid:
            raise transport.RemoteError("not_found", "no mission has run here", "mission_id")
        got = self.store.get(mid)
        if got is None:
            raise transport.RemoteError("not_found", f"no mission {mid!r}", "mission_id")
        snap, result = got
        return json.dumps({"mission_id": mid, "status": snap["status"], "result": result}).encode()

    def _map(self, _: bytes) -> bytes:
        with self._lock:
            snap = self._snapshot
        if snap is None:
            return json.dumps(
                {
                    "schema": "roomhear.map/1",
                    "mission_id": None,
                    "status": "idle",
                    "walls": [],
                    "corners": [],
                    "dimensions": [],
                    "trajectory": [],
                    "stops": 0,
                    "measurements": 0,
                }
            ).encode()
        return json.dumps(snap).encode()

    # --- the mission thread ---------------------------------------------------------
    def _run(self, mid: str, cfg: MissionConfig) -> None:
        planner = make_planner(cfg)
        base = BaseProxy(self.s, self.robot, self.timeout_s)
        arms = ArmsProxy(self.s, self.robot, self.timeout_s)
        audio = AudioProxy(self.s, self.robot, self.timeout_s)
        first = map_snapshot(planner, [], Counters(), mid)
        self.store.begin(mid, cfg.model_dump(mode="json"), first)
        self._publish(first)

        def observe(p: Planner, trajectory: list[list[float]], k: Counters) -> None:
            snap = map_snapshot(p, trajectory, k, mid)
            self.store.save(mid, snap)
            self._publish(snap)

        try:
            result = run_mission(base, arms, audio, cfg, planner=planner, observer=observe)
            result["mission_id"] = mid
            snap = map_snapshot(planner, result["trajectory"], Counters(measurements=result["measurements"]), mid)
            self.store.save(mid, snap, result)
        except Exception as exc:  # a driver fault ends the mission; the map so far is kept
            planner.map.status = "failed"
            snap = map_snapshot(planner, [], Counters(), mid)
            snap["error"] = f"{type(exc).__name__}: {exc}"
            with self._lock:
                old = self._snapshot or {}
            snap["trajectory"] = old.get("trajectory", [])
            self.store.save(mid, snap)
            traceback.print_exc()
        self._publish(snap)

    def _publish(self, snap: dict[str, Any]) -> None:
        with self._lock:
            self._snapshot = snap
        self.progress.put(
            json.dumps(
                {k: snap[k] for k in ("mission_id", "status", "stops", "measurements")} | {"walls": len(snap["walls"])}
            ).encode()
        )

    def wait(self, timeout_s: float | None = None) -> None:
        t = self._thread
        if t is not None:
            t.join(timeout_s)

    def close(self) -> None:
        self.svc.close()
        self.store.close()


def main(argv: list[str] | None = None) -> int:
    """``roomhear planner --rig RIG.toml [--connect EP] [--db FILE]``."""
    import argparse
    import signal

    from roomhear_svc.contracts.rig import load_rig

    ap = argparse.ArgumentParser(prog="roomhear planner")
    ap.add_argument("--rig", required=True)
    ap.add_argument("--connect", action="append")
    ap.add_argument("--db", help="map database (default: the rig file's planner.db)")
    args = ap.parse_args(argv)
    rig = load_rig(args.rig)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    cfg = transport.config(rig.zenoh.mode, args.connect or rig.zenoh.connect, rig.zenoh.listen, rig.zenoh.config_file)
    with transport.session(cfg) as s:
        svc = PlannerService(s, rig.robot, args.db or rig.planner.db, rig.planner.driver_timeout_s)
        stop.wait()
        svc.close()
    return 0
