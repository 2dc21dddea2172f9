"""Mutual TLS and access control (deploy/zenoh/router-tls-acl.json5), run as shipped.

Certificates come from deploy/zenoh/make-certs.sh; the router and the clients
load the deploy files with only their paths and port rewritten. What the ACL
promises is checked from each side: the planner commands the drivers, nobody
else does (an operator, another driver); a driver answers only its own keys;
anyone authenticated reads the map,
watches states and sends an emergency stop; a client without a certificate
from this CA gets no session at all.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import time
from pathlib import Path

import pytest
import zenoh

from roomhear_svc import transport
from tests.services import ROOT, free_port

pytestmark = [
    pytest.mark.services,
    pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is needed for the certificates"),
]


def certs(where: Path) -> Path:
    subprocess.run(["sh", str(ROOT / "deploy/zenoh/make-certs.sh"), str(where)], check=True, capture_output=True)
    return where


def deployed(src: str, tls: Path, role: str, port: int, out: Path) -> str:
    """A deploy config with the certificate directory, the role's certificate and the port replaced."""
    txt = (ROOT / "deploy/zenoh" / src).read_text().replace("/etc/roomhear/tls", str(tls))
    txt = txt.replace("planner-key.pem", f"{role}-key.pem").replace("planner.pem", f"{role}.pem")
    txt = re.sub(r"tls/[0-9.]+:7447", f"tls/127.0.0.1:{port}", txt)
    path = out / f"{role}-{src}"
    path.write_text(txt)
    return str(path)


def answered(s, key_expr: str) -> bytes | None:
    try:
        return transport.call(s, key_expr, b"", 1.5)
    except transport.NoReply:
        return None


def test_only_the_planner_commands_drivers_and_anyone_authenticated_reads(tmp_path):
    tls = certs(tmp_path / "tls")
    port = free_port()

    def client(role: str):
        return transport.session(
            transport.config("client", extra=deployed("client-tls.json5", tls, role, port, tmp_path))
        )

    router_cfg = transport.config("router", extra=deployed("router-tls-acl.json5", tls, "router", port, tmp_path))
    with (
        transport.session(router_cfg),
        client("arms") as arms,
        client("base") as base,
        client("planner") as planner,
        client("operator") as operator,
    ):
        moved: list[str] = []
        stops: list[str] = []
        states: list[bytes] = []
        seen_alive: list[str] = []
        drivers = []
        for s, name in ((arms, "arms"), (base, "base")):
            svc = transport.Service(s, "rh1", name)
            svc.serve("set" if name == "arms" else "move", lambda p, n=name: moved.append(n) or b"{}")
            svc.alive()
            drivers.append(svc)
            s.declare_subscriber("roomhear/rh1/estop", lambda smp, n=name: stops.append(n))
        impostor = transport.Service(arms, "rh1", "audio")  # the arms' certificate posing as the audio driver
        impostor.serve("measure", lambda p: moved.append("impostor") or b"{}")
        drivers.append(impostor)
        mapsvc = transport.Service(planner, "rh1", "planner")
        mapsvc.serve("map", lambda p: b'{"walls": []}', key_expr="roomhear/rh1/map")
        operator.declare_subscriber("roomhear/rh1/arms/state", lambda smp: states.append(smp.payload.to_bytes()))
        planner.liveliness().declare_subscriber(
            "roomhear/rh1/alive/*", lambda smp: seen_alive.append(str(smp.key_expr)), history=True
        )
        time.sleep(1.0)

        assert answered(planner, "roomhear/rh1/arms/set") == b"{}"
        assert answered(planner, "roomhear/rh1/base/move") == b"{}"
        assert moved == ["arms", "base"]
        assert answered(operator, "roomhear/rh1/arms/set") is None  # denied: nothing moves
        assert answered(arms, "roomhear/rh1/base/move") is None  # a driver cannot command another
        assert answered(planner, "roomhear/rh1/audio/measure") is None  # nor answer another's keys
        assert moved == ["arms", "base"]

        assert answered(operator, "roomhear/rh1/map") == b'{"walls": []}'
        assert answered(base, "roomhear/rh1/map") == b'{"walls": []}'
        arms.put("roomhear/rh1/arms/state", b'{"rotation_rad": 0}')
        operator.put("roomhear/rh1/estop", b"")
        deadline = time.monotonic() + 3.0
        while (len(stops) < 2 or not states) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert sorted(stops) == ["arms", "base"]  # an operator's emergency stop reaches every driver
        assert states == [b'{"rotation_rad": 0}']
        assert {"roomhear/rh1/alive/arms", "roomhear/rh1/alive/base"} <= set(seen_alive)
        for svc in (*drivers, mapsvc):
            svc.close()


def test_a_client_without_a_certificate_of_the_ca_gets_no_session(tmp_path):
    tls = certs(tmp_path / "tls")
    rogue = certs(tmp_path / "rogue")  # a CA of its own: same role names, not trusted
    port = free_port()
    router_cfg = transport.config("router", extra=deployed("router-tls-acl.json5", tls, "router", port, tmp_path))
    with transport.session(router_cfg):
        bare = transport.config("client", [f"tls/127.0.0.1:{port}"])
        bare.insert_json5("transport/link/tls/root_ca_certificate", f'"{tls / "ca.pem"}"')
        with pytest.raises(Exception, match="[Uu]nable to connect"):
            zenoh.open(bare)
        forged = deployed("client-tls.json5", rogue, "planner", port, tmp_path / "rogue")
        cfg = transport.config("client", extra=forged)
        cfg.insert_json5("transport/link/tls/root_ca_certificate", f'"{tls / "ca.pem"}"')
        with pytest.raises(Exception, match="[Uu]nable to connect"):
            zenoh.open(cfg)


@pytest.mark.slow
def test_the_deploy_runs_a_mission_under_tls_and_the_acl_and_refuses_an_impostor(tmp_path, monkeypatch):
    """``roomhear up`` on the shipped ACL, each service with its own certificate: a mission maps the
    room; declared publications arrive; a driver's certificate can neither command, nor publish
    or hold liveliness as another service; a driver restarted while latched comes up latched."""
    import json as _json
    import os
    import signal

    from roomhear_svc.client import RobotClient
    from roomhear_svc.config import MissionConfig
    from roomhear_svc.up import running
    from tests.test_faults import AUDIO, WORLD, child_pid, first_answer_after_restart

    tls = certs(tmp_path / "tls")
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    router = deployed("router-tls-acl.json5", tls, "router", port, tmp_path)
    rig = tmp_path / "rig.toml"
    rig.write_text(
        f'robot = "rh1"\n[zenoh]\nmode = "client"\nconnect = ["{ep}"]\ntls_dir = "{tls}"\nrouter_config = "{router}"\n'
        '[base]\nbackend = "sim"\n[arms]\nbackend = "sim"\n[audio]\nbackend = "sim"\n'
    )
    monkeypatch.setenv("ROOMHEAR_TLS_DIR", str(tls))  # the operator's certificate, for the clients below

    def client(role: str):
        return transport.session(transport.config("client", [ep], tls=transport.Tls(str(tls), role)))

    with (
        running(str(rig), WORLD, AUDIO, str(tmp_path / "map.sqlite"), endpoint=ep, announce=False),
        client("operator") as op,
        client("arms") as impostor,
    ):
        states: list[bytes] = []
        op.declare_subscriber("roomhear/rh1/*/state", lambda smp: states.append(smp.payload.to_bytes()))
        with RobotClient(ep) as robot:
            res = robot.run_mission(MissionConfig(planner="fast", seed=5))
        assert res["success"] and len(res["walls"]) == 4
        assert any(b'"x_m"' in p for p in states), "base/state never reached a subscriber"  # declared publisher

        # an impostor with a driver's certificate: no command, no other service's keys, no liveliness
        seen: list[bytes] = []
        op.declare_subscriber("roomhear/rh1/base/state", lambda smp: seen.append(smp.payload.to_bytes()))
        op.declare_subscriber("roomhear/rh1/planner/safety", lambda smp: seen.append(smp.payload.to_bytes()))
        impostor.put("roomhear/rh1/base/state", b'{"forged": 1}')
        impostor.put("roomhear/rh1/planner/safety", b'{"forged": 1}')
        token = impostor.liveliness().declare_token("roomhear/rh1/alive/ghost")
        assert answered(impostor, "roomhear/rh1/base/move") is None
        assert answered(op, "roomhear/rh1/arms/set") is None
        time.sleep(1.0)
        assert not any(b"forged" in p for p in seen)
        alive = {str(r.ok.key_expr) for r in op.liveliness().get("roomhear/rh1/alive/*", timeout=2.0) if r.ok}
        assert "roomhear/rh1/alive/ghost" not in alive and "roomhear/rh1/alive/planner" in alive
        token.undeclare()

        # a driver restarted while the robot is latched asks exact keys and comes up latched
        transport.send_estop(op, "rh1")
        deadline = time.monotonic() + 5
        while not _json.loads(transport.call(op, "roomhear/rh1/planner/safety", b"", 2.0))["estopped"]:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        old = child_pid(ep, "driver", "arms")
        os.kill(old, signal.SIGKILL)
        st = _json.loads(first_answer_after_restart(ep, op, old, ("driver", "arms"), "roomhear/rh1/arms/safety"))
        assert st["estopped"] and not st["unknown"]  # latched for the robot's stop, learned under the ACL
        with RobotClient(ep) as robot:
            robot.rearm()
        assert not _json.loads(transport.call(op, "roomhear/rh1/arms/safety", b"", 2.0))["estopped"]
