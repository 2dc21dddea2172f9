"""The user's path (issue 41): the real command line in a subprocess, as a user would see it.

Every check is on what a user sees (exit code, the last line, no traceback) and on the simulator's
truth (the room's height, the robot's pose), never on a figure copied from a run.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.services import ROOT, free_port

ROOMHEAR = [sys.executable, "-m", "roomhear_svc.cli"]


def cli(*args: str, env: dict[str, str] | None = None, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*ROOMHEAR, *args], capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT, check=False
    )


def one_line_error(p: subprocess.CompletedProcess[str], *words: str) -> str:
    """The failure as the user sees it: non-zero, no traceback, its last line naming ``words``."""
    text = p.stdout + p.stderr
    assert p.returncode != 0, text
    assert "Traceback" not in text, text
    last = p.stderr.strip().splitlines()[-1]
    for w in words:
        assert w in last, last
    return last


def children_of(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True, check=False).stdout
    return [int(x) for x in out.split()]


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie is dead
        return f.read().split(")")[-1].split()[0] != "Z"


class Up:
    """``roomhear up`` in a subprocess with a state folder of its own."""

    def __init__(self, tmp: Path, *world: str, port: int | None = None, state: Path | None = None) -> None:
        self.endpoint = f"tcp/127.0.0.1:{port or free_port()}"
        self.env = {**os.environ, "XDG_STATE_HOME": str(state or tmp / "state")}
        self.p = subprocess.Popen(
            [*ROOMHEAR, "up", *world, "--listen", self.endpoint],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=self.env,
            cwd=ROOT,
        )
        self.lines: list[str] = []
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.append(line)
            if "listening on" in line:
                break
        else:
            raise AssertionError("".join(self.lines))
        self.children = children_of(self.p.pid)

    def stop(self) -> float:
        t = time.monotonic()
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            self.p.wait(30)
        return time.monotonic() - t


@pytest.fixture(scope="module")
def robot(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Up]:
    up = Up(tmp_path_factory.mktemp("up"), "--room", "6x5x3", "--seed", "1")
    yield up
    up.stop()


def truth(up: Up) -> dict:
    from roomhear_svc import transport

    with transport.session(transport.config("client", [up.endpoint])) as s:
        return json.loads(transport.call(s, "roomhear/rh1/sim/truth", b"{}"))


# --- 1. the world is the running robot's -------------------------------------------------------------
@pytest.mark.services
@pytest.mark.slow
def test_a_client_maps_the_world_up_runs_not_its_own_default(robot, tmp_path):
    out = tmp_path / "res.json"
    p = cli("mission", "--connect", robot.endpoint, "--seed", "1", "--planner", "fast", "--out", str(out))
    assert p.returncode == 0, p.stdout + p.stderr
    res = json.loads(out.read_text())
    assert res["config"]["space"] == "3d"  # main planned a flat world here, and failed
    assert abs(res["height_m"] - truth(robot)["height_m"]) < 0.01
    # one human line per stop; the planner's JSON only with --json
    stops = [ln for ln in p.stdout.splitlines() if ln.startswith("stop ")]
    assert stops and not any(ln.startswith("progress: {") for ln in p.stdout.splitlines())
    assert len(stops) == len(set(stops)), "a progress line printed twice"
    assert int(stops[-1].split()[1]) == res["stops"]


@pytest.mark.services
def test_a_world_option_that_contradicts_the_running_world_is_refused(robot):
    one_line_error(cli("mission", "--connect", robot.endpoint, "--room", "6x5"), "--room", "running robot")
    one_line_error(cli("mission", "--connect", robot.endpoint, "--snr", "30"), "--snr", "roomhear up")


# --- 2. every failure is one line --------------------------------------------------------------------
@pytest.mark.services
def test_failures_a_user_can_cause_are_one_line_each(robot, tmp_path):
    dead = f"tcp/127.0.0.1:{free_port()}"
    one_line_error(cli("map", "--connect", dead), "cannot connect", dead)
    one_line_error(cli("mission", "--connect", "localhost:7447"), "--connect", "tcp/127.0.0.1:7447")
    one_line_error(cli("map", "--connect", robot.endpoint, "--robot", "rh9"), "'rh9'", "--robot")
    one_line_error(cli("up", "--rig", str(tmp_path / "none.toml")), "--rig")
    bad = tmp_path / "bad.toml"
    bad.write_text("robot = 'rh1'\n[arms]\nbackend = 'no-such-backend'\n")
    one_line_error(cli("up", "--rig", str(bad)), "--rig")
    typo = ["driver", "arms", "--rig", "deploy/rigs/sim.toml", "--connect", robot.endpoint]
    one_line_error(cli(*typo, "--options", '{"bogsu": 1}'), "bogsu")
    # a second up on a port in use (its own state folder: the port is what clashes)
    port = robot.endpoint.rsplit(":", 1)[1]
    env = {**os.environ, "XDG_STATE_HOME": str(tmp_path / "other")}
    one_line_error(cli("up", "--listen", robot.endpoint, env=env), "port is in use", port)


@pytest.mark.services
def test_a_second_mission_while_one_runs_says_how_to_cancel_it(robot):
    first = start("mission", "--connect", robot.endpoint, "--seed", "2")
    try:
        assert first.stdout is not None
        first.stdout.readline()  # started
        one_line_error(cli("mission", "--connect", robot.endpoint), "still running", "roomhear cancel")
    finally:
        cancelled = cli("cancel", "--connect", robot.endpoint)
        assert cancelled.returncode == 0, cancelled.stderr
        first.wait(60)


def socketcan_available() -> bool:
    try:
        socket.socket(socket.PF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except (OSError, AttributeError):
        return False
    return True


@pytest.mark.services
@pytest.mark.skipif(socketcan_available(), reason="this kernel has SocketCAN: the failure cannot be shown")
def test_no_socketcan_is_one_line_that_says_what_to_do(robot):
    p = cli("driver", "arms", "--rig", "deploy/rigs/real-rig.example.toml", "--connect", robot.endpoint)
    one_line_error(p, "SocketCAN", "virtual", "docs/hardware.md")


@pytest.mark.services
def test_an_audio_device_that_is_not_there_is_one_line(robot):
    """With PortAudio here the device is refused, the list given; without it, that is what is said."""
    p = cli("driver", "audio", "--rig", "deploy/rigs/real-rig.example.toml", "--connect", robot.endpoint)
    last = one_line_error(p)
    assert "PortAudio" in last or "device" in last, last


# --- 3. cancel ---------------------------------------------------------------------------------------
def start(*args: str) -> subprocess.Popen[str]:
    """A ``roomhear`` command left running, its output piped (to read its progress as it comes)."""
    return subprocess.Popen([*ROOMHEAR, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)


def wait_for_stop_lines(p: subprocess.Popen[str], n: int) -> list[str]:
    """Read the mission's progress until it says stop ``n``."""
    assert p.stdout is not None
    seen: list[str] = []
    for line in p.stdout:
        seen.append(line)
        if line.startswith("stop ") and int(line.split()[1]) >= n:
            return seen
    raise AssertionError("".join(seen))


@pytest.mark.services
@pytest.mark.slow
def test_cancel_ends_the_mission_stops_the_robot_and_keeps_the_map(robot):
    m = start("mission", "--connect", robot.endpoint, "--seed", "3")
    wait_for_stop_lines(m, 2)
    c = cli("cancel", "--connect", robot.endpoint)
    assert c.returncode == 0 and "cancelled" in c.stdout, c.stdout + c.stderr
    out, err = m.communicate(timeout=60)
    assert m.returncode == 130 and "Traceback" not in err, out + err
    assert "FAILED: cancelled" in out
    pose = truth(robot)["pose"]
    time.sleep(1.0)
    assert truth(robot)["pose"] == pose  # nothing moves after the cancel
    from roomhear_svc.client import RobotClient

    with RobotClient(robot.endpoint) as r:
        st = r.result()
        assert st["status"] == "failed" and st["result"]["reason"] == "cancelled"
        assert r.map()["stops"] >= 2  # the map so far is kept
    one_line_error(cli("cancel", "--connect", robot.endpoint), "no mission is running")


@pytest.mark.services
@pytest.mark.slow
def test_ctrl_c_on_a_client_cancels_its_mission(robot):
    m = start("mission", "--connect", robot.endpoint, "--seed", "4")
    wait_for_stop_lines(m, 1)
    m.send_signal(signal.SIGINT)
    out, err = m.communicate(timeout=60)
    assert m.returncode == 130 and "Traceback" not in err, out + err
    from roomhear_svc.client import RobotClient

    with RobotClient(robot.endpoint) as r:
        assert r.result()["result"]["reason"] == "cancelled"  # the robot does not keep going


@pytest.mark.slow
def test_ctrl_c_on_an_in_process_mission_writes_what_it_has(tmp_path):
    out = tmp_path / "res.json"
    m = start("mission", "--room", "6x5", "--seed", "2", "--out", str(out))
    wait_for_stop_lines(m, 2)
    m.send_signal(signal.SIGINT)
    _, err = m.communicate(timeout=60)
    assert m.returncode == 130 and "Traceback" not in err, err
    res = json.loads(out.read_text())
    assert res["success"] is False and res["reason"] == "cancelled" and res["stops"] >= 2


# --- 4. one instance per state folder; services die with up --------------------------------------------
@pytest.mark.services
@pytest.mark.slow
def test_one_state_folder_one_instance_and_the_services_die_with_up(tmp_path):
    state = tmp_path / "state"
    first = Up(tmp_path, "--room", "6x5", state=state)
    try:
        second = cli("up", "--room", "6x5", "--listen", f"tcp/127.0.0.1:{free_port()}", env=first.env)
        one_line_error(second, f"pid {first.p.pid}", first.endpoint)
        assert first.p.poll() is None and all(alive(c) for c in first.children)  # the second changed nothing
        assert len(first.children) == 5
        first.p.kill()  # SIGKILL: up cannot stop anything itself
        first.p.wait()
        deadline = time.monotonic() + 10
        while any(alive(c) for c in first.children) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(alive(c) for c in first.children), "services outlived a killed up"
        # its lock went with it (the kernel's flock): the state folder is free again
        from roomhear_svc.statelock import is_held

        assert not is_held(str(state / "roomhear" / "rh1" / "map.sqlite"))
    finally:
        first.stop()


# --- 6. help and messages -----------------------------------------------------------------------------
def test_version_help_and_messages_name_what_the_user_typed():
    from roomhear_svc import __version__

    v = cli("--version")
    assert v.returncode == 0 and v.stdout.strip() == f"roomhear {__version__}"
    h = cli("mission", "--help").stdout
    assert "(default: 200)" in h and "{evidence,walls,paper}" in h and "(default: paper)" in h
    for cmd in ("locate", "up", "cancel", "devices", "world", "urdf"):
        assert cmd in cli("--help").stdout
    assert "roomhear.locate/2" in cli("locate", "--help").stdout
    one_line_error(cli("mission", "--heading", "inf"), "--heading: a finite angle in degrees")
    last = one_line_error(cli("mission", "--room", "6x5", "--start", "10,10"), "--start", "(10, 10)")
    assert "np." not in last
    one_line_error(cli("mission", "--room", "-6x5x3"), "--room", "(0.5, 100]")


def test_the_sound_devices_are_listed_or_the_missing_library_named():
    p = cli("devices")
    text = p.stdout + p.stderr
    assert "Traceback" not in text
    assert ("index" in p.stdout and p.returncode == 0) or "PortAudio" in text or "no sound device" in text


# --- 7. the picture says when the map is not a success -------------------------------------------------
@pytest.mark.slow
def test_a_failed_mission_s_picture_says_so(tmp_path):
    from roomhear_svc.plots import verdict

    out = tmp_path / "res.json"
    p = cli(
        "mission",
        "--room",
        "6x5",
        "--seed",
        "1",
        "--max-stops",
        "1",
        "--out",
        str(out),
        "--plot",
        str(tmp_path / "m.png"),
    )
    assert p.returncode == 1, p.stderr
    res = json.loads(out.read_text())
    assert not res["success"] and verdict(res).startswith("FAILED")
    assert (tmp_path / "m.png").stat().st_size > 0


# --- 4, last: up stopped while a mission runs (it ends the module's robot) ---------------------------
@pytest.mark.services
@pytest.mark.slow
def test_up_stopped_mid_mission_stops_every_service(robot):
    """The module's last test: it stops the module's robot."""
    up = robot
    m = start("mission", "--connect", up.endpoint, "--seed", "2")
    try:
        wait_for_stop_lines(m, 1)
        took = up.stop()
        assert up.p.returncode == 0
        assert not any(alive(c) for c in up.children)
        assert took < 10.0, f"up took {took:.1f} s to stop"  # a hang, not the speed (docs/reliability.md)
    finally:
        m.kill()
        m.wait()


# --- the README's service flow, as written -------------------------------------------------------------
def readme_block(marker: str) -> str:
    text = (ROOT / "README.md").read_text()
    after = text[text.index(marker) :]
    return after[after.index("```sh\n") + 6 : after.index("\n```", after.index("```sh\n"))]


@pytest.mark.services
@pytest.mark.slow
@pytest.mark.skipif(not (ROOT / ".venv" / "bin" / "activate").exists(), reason="no .venv here (make test makes it)")
def test_the_readme_service_flow_runs_as_written(tmp_path):
    """The block's commands, run by bash in a scratch folder; only the port is a free one (7447 may be
    a running robot's, or rmw_zenoh's router's)."""
    block = readme_block("this block runs in CI as written")
    assert "7447" in block and "roomhear up" in block
    script = block.replace("7447", str(free_port())).replace(". .venv/bin/activate", f". {ROOT}/.venv/bin/activate")
    env = {**os.environ, "XDG_STATE_HOME": str(tmp_path / "state")}
    p = subprocess.run(
        ["bash", "-e", "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300, check=False
    )
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stdout + p.stderr
    res = json.loads((tmp_path / "result.json").read_text())
    assert res["success"] and res["config"]["space"] == "3d"
    assert abs(res["height_m"] - res["truth"]["height_m"]) < 0.01  # the world up runs, 6 x 5 x 3 m
    the_map = json.loads((tmp_path / "map.json").read_text())
    assert the_map["mission_id"] == res["mission_id"] and (tmp_path / "map.png").stat().st_size > 0
