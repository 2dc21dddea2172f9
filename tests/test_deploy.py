"""Every file under deploy/ is loaded by the code that uses it."""

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
import zenoh

from roomhear_svc.cli import build_parser
from roomhear_svc.contracts.rig import RigError, load_rig, parse_rig

DEPLOY = Path(__file__).resolve().parent.parent / "deploy"
SUBCOMMANDS = set(build_parser()._subparsers._group_actions[0].choices)  # noqa: SLF001


@pytest.mark.parametrize("path", sorted((DEPLOY / "rigs").glob("*.toml")), ids=lambda p: p.name)
def test_rig_files_validate(path):
    rig = load_rig(path)
    assert rig.robot
    for kind in ("base", "arms", "audio"):
        section = getattr(rig, kind)
        if section.backend == "odrive_can":  # the backend's own options model accepts them
            from drivers.arms.backends.odrive_can import ArmsCanOptions
            from drivers.base.backends.odrive_can import BaseCanOptions

            (BaseCanOptions if kind == "base" else ArmsCanOptions)(**section.options)
        if section.backend == "odrive_can_sim":
            from drivers.arms.backends.odrive_can_sim import ArmsCanSimOptions
            from drivers.base.backends.odrive_can_sim import BaseCanSimOptions

            (BaseCanSimOptions if kind == "base" else ArmsCanSimOptions)(**section.options)
        if section.backend == "sounddevice":
            from drivers.audio.backends.sounddevice import SoundDeviceOptions

            SoundDeviceOptions(**section.options)
        if section.backend == "sim" and kind == "audio":
            from drivers.audio.backends.sim import SimAudioOptions

            SimAudioOptions(**section.options)


@pytest.mark.parametrize("path", sorted((DEPLOY / "zenoh").glob("*.json5")), ids=lambda p: p.name)
def test_zenoh_configs_load(path):
    zenoh.Config.from_file(str(path))


@pytest.mark.parametrize(
    ("patch", "field"),
    [
        ({"robot": "r 1"}, "robot"),
        ({"base": {"backend": "teleporter"}}, "base.backend"),
        ({"zenoh": {"connect": ["localhost:7447"]}}, "zenoh.connect"),
        ({"arms": {}}, "arms.backend"),
        ({"planner": {"driver_timeout_s": -1}}, "planner.driver_timeout_s"),
        ({"colour": "red"}, "colour"),
    ],
)
def test_bad_rig_files_name_the_field(patch, field):
    data = {"base": {"backend": "sim"}, "arms": {"backend": "sim"}, "audio": {"backend": "sim"}, **patch}
    with pytest.raises(RigError) as e:
        parse_rig(data)
    assert str(e.value).startswith(field)


def test_unreadable_rig_files_say_so(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("robot = [")
    with pytest.raises(RigError, match="not valid TOML"):
        load_rig(bad)
    with pytest.raises(RigError, match="cannot read"):
        load_rig(tmp_path / "missing.toml")


def _roomhear_args(cmd: str) -> list[str]:
    parts = shlex.split(cmd)
    return parts[parts.index(next(p for p in parts if p.endswith("roomhear"))) + 1 :]


@pytest.mark.parametrize("path", sorted((DEPLOY / "systemd").glob("*.service")), ids=lambda p: p.name)
def test_systemd_units_run_real_subcommands(path):
    text = path.read_text()
    assert "Restart=on-failure" in text
    exec_start = re.search(r"^ExecStart=(.+)$", text, re.M).group(1).replace("%i", "base")
    args = _roomhear_args(exec_start)
    assert args[0] in SUBCOMMANDS
    head = args[:2] if args[0] == "driver" else args[:1]
    out = subprocess.run(
        [sys.executable, "-m", "roomhear_svc.cli", *head, "--help"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr


def test_compose_services_use_real_subcommands_and_files():
    comp = yaml.safe_load((DEPLOY / "compose.yaml").read_text())
    names = set(comp["services"])
    assert {"router", "sim", "base", "arms", "audio", "planner"} <= names
    for name, svc in comp["services"].items():
        cmd = svc["command"]
        if name == "certs":  # a one-shot shell step: the certificate script it runs is in the repo
            assert (DEPLOY / "zenoh" / "make-certs.sh").exists() and "make-certs.sh" in " ".join(svc["entrypoint"])
            continue
        assert cmd[0] in SUBCOMMANDS
        if "--rig" in cmd:
            assert (DEPLOY.parent / cmd[cmd.index("--rig") + 1]).exists()


def test_the_shipped_deploy_is_locked():
    """Plain TCP listens only on loopback; what the units and the containers run is TLS under the ACL;
    a networked rig connects with its own certificates, as a client (peers bypass the router's rules)."""
    import json as _json

    def listens(name: str) -> list[str]:
        return _json.loads(zenoh.Config.from_file(str(DEPLOY / "zenoh" / name)).get_json("listen/endpoints"))

    for plain in ("router.json5", "peer.json5"):
        assert listens(plain) and all(e.startswith("tcp/127.0.0.1:") for e in listens(plain)), plain
    acl = zenoh.Config.from_file(str(DEPLOY / "zenoh" / "router-tls-acl.json5"))
    assert all(e.startswith("tls/") for e in listens("router-tls-acl.json5"))
    assert _json.loads(acl.get_json("access_control/enabled")) is True
    assert _json.loads(acl.get_json("access_control/default_permission")) == "deny"
    assert _json.loads(acl.get_json("transport/link/tls/enable_mtls")) is True
    assert (
        "--config /etc/roomhear/zenoh/router-tls-acl.json5" in (DEPLOY / "systemd/roomhear-router.service").read_text()
    )
    comp = yaml.safe_load((DEPLOY / "compose.yaml").read_text())
    assert comp["services"]["router"]["command"][-1].endswith("router-tls-acl.json5")
    for name, svc in comp["services"].items():
        cmd = svc["command"]
        if "--connect" in cmd:
            assert cmd[cmd.index("--connect") + 1].startswith("tls/") and "--tls-dir" in cmd, name
        if "--rig" in cmd:
            z = load_rig(DEPLOY.parent / cmd[cmd.index("--rig") + 1]).zenoh
            assert z.mode == "client" and z.tls_dir and all(e.startswith("tls/") for e in z.connect), name
    real = load_rig(DEPLOY / "rigs" / "real-rig.example.toml").zenoh
    assert real.mode == "client" and real.tls_dir and all(e.startswith("tls/") for e in real.connect)
    with pytest.raises(RigError, match="tls_dir"):  # peers would link past the router's rules
        parse_rig(
            {"zenoh": {"mode": "peer", "tls_dir": "/etc/roomhear/tls"}}
            | {k: {"backend": "sim"} for k in ("base", "arms", "audio")}
        )
