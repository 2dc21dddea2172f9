"""A client of a running robot: start a mission and wait for its result, read the map, stop and re-arm.

What ``roomhear mission --connect``, ``roomhear map``, ``estop`` and ``rearm`` do, for scripts, tests
and benchmarks. One Zenoh session per client (a context manager), in client mode to the endpoint.

    with RobotClient("tcp/127.0.0.1:7448") as robot:
        result = robot.run_mission(MissionConfig(planner="fast", seed=1))
        print(robot.map()["corners"])
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Callable
from typing import Any

from roomhear_svc import transport
from roomhear_svc.contracts import keys
from roomhear_svc.contracts.status import MissionStatus
from roomhear_svc.watch import rearm_latest

RESULT_POLL_S = 0.2  # a mission's status is asked this often while no end was heard
PLANNER_GONE_S = 120.0  # a planner silent this long is not restarting


class ClientError(RuntimeError):
    pass


class RobotClient:
    def __init__(self, endpoint: str, robot: str = "rh1", timeout_s: float = 10.0) -> None:
        self.endpoint, self.robot, self.timeout_s = endpoint, robot, timeout_s
        self._session: Any = None

    def __enter__(self) -> RobotClient:
        self._cm = transport.session(transport.config("client", [self.endpoint]))
        self._session = self._cm.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._cm.__exit__(*exc)

    def _call(self, key: str, payload: bytes = b"{}", timeout_s: float | None = None) -> Any:
        return json.loads(transport.call(self._session, key, payload, timeout_s or self.timeout_s))

    def map(self, mission_id: str | None = None) -> dict[str, Any]:
        """The current map (``roomhear.map/2``), or that mission's stored one."""
        payload = json.dumps({"mission_id": mission_id}).encode() if mission_id else b""
        out: dict[str, Any] = self._call(keys.map_(self.robot), payload)
        return out

    def result(self, mission_id: str | None = None) -> dict[str, Any]:
        """``{"mission_id", "status", "result"}`` of that mission (default: the last)."""
        out: dict[str, Any] = self._call(
            transport.key(self.robot, "planner", "result"), json.dumps({"mission_id": mission_id}).encode()
        )
        return out

    def estop(self) -> None:
        """Every driver halts and stays halted until ``rearm``."""
        transport.send_estop(self._session, self.robot)
        time.sleep(0.2)  # let the sample leave before the session may close

    def rearm(self) -> int:
        """Release the emergency stops seen so far (not one that comes meanwhile); the latch's number."""
        return rearm_latest(
            self._session, keys.verb(self.robot, "planner", "safety"), keys.rearm(self.robot), self.timeout_s
        )

    def _sim(self, verb: str) -> dict[str, Any] | None:
        """A simulated world's query (``sim/<verb>``); None where nothing answers it: a real rig has no world."""
        try:
            out: dict[str, Any] = self._call(transport.key(self.robot, "sim", verb), b"{}", 5.0)
        except (transport.NoReply, transport.RemoteError):
            return None
        return out

    def truth(self) -> dict[str, Any] | None:
        """The simulated world's truth; None on a real rig."""
        return self._sim("truth")

    def cancel(self, mission_id: str | None = None) -> str:
        """End that mission (default: the one running), its motors stopped; its id."""
        if mission_id is None:
            st = self.result()
            if not MissionStatus(st["status"]).resumable:
                raise ClientError(f"no mission is running (the last, {st['mission_id']}, is {st['status']})")
            mission_id = str(st["mission_id"])
        self._call(transport.key(self.robot, "planner", "cancel"), json.dumps({"mission_id": mission_id}).encode())
        return mission_id

    def world(self) -> dict[str, Any] | None:
        """The options the running simulated world was made from (``sim/world``); None on a real rig."""
        return self._sim("world")

    def run_mission(self, cfg: Any, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
        """Start a mission (a ``MissionConfig``), wait for its end, return its ``roomhear.mission/2`` result.

        Ctrl-C while it runs cancels it (the motors stop) and returns its result so far, ``cancelled``.

        The planner publishes an ended status with the mission's last observation and again once the
        result is stored; from the first on the result is asked for every 5 ms (the planner says
        "running" until it is stored), not at the next poll. The poll stays for a lost publication
        and for a planner that restarts (it resumes from its database).
        """
        ended = threading.Event()
        mid = ""

        def on_progress(sample: Any) -> None:
            text = sample.payload.to_bytes().decode()
            if progress:
                progress(text)
            with contextlib.suppress(ValueError, TypeError, KeyError):
                p = json.loads(text)
                if p["mission_id"] == mid and not MissionStatus(p["status"]).resumable:
                    ended.set()

        s = self._session
        sub = s.declare_subscriber(transport.key(self.robot, "planner", "progress"), on_progress)
        try:
            start = self._call(transport.key(self.robot, "planner", "start"), cfg.model_dump_json().encode())
            mid = start["mission_id"]
            if progress:
                progress(f"mission {mid} started")
            try:
                st = self._wait(mid, ended)
            except KeyboardInterrupt:  # Ctrl-C: the mission is this client's, so it ends with it
                self.cancel(mid)
                st = self._wait(mid, ended)
        finally:
            sub.undeclare()
        if st["result"] is None:
            raise ClientError(f"mission {mid} ended without a result (status {st['status']}); see the planner's log")
        res: dict[str, Any] = st["result"]
        return res

    def _wait(self, mid: str, ended: threading.Event) -> dict[str, Any]:
        quiet_since: float | None = None
        while True:
            if ended.is_set():  # the result is being built and stored
                time.sleep(0.005)
            else:
                ended.wait(RESULT_POLL_S)
            try:
                st = self.result(mid)
            except transport.NoReply:  # the planner restarting: it resumes the mission from its database
                quiet_since = quiet_since or time.monotonic()
                if time.monotonic() - quiet_since > PLANNER_GONE_S:
                    raise ClientError(f"the planner has not answered for {PLANNER_GONE_S:.0f} s") from None
                continue
            quiet_since = None
            if not MissionStatus(st["status"]).resumable:
                return st


def run(endpoint: str, cfg: Any, robot: str = "rh1", progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """A mission through the services at ``endpoint``; in a simulated world, with its errors against the truth."""
    from roomhear_svc.mission import add_truth

    with RobotClient(endpoint, robot, transport.DEFAULT_TIMEOUT_S) as robot_:
        res = robot_.run_mission(cfg, progress)
        truth = robot_.truth()
    return add_truth(res, truth) if truth else res
