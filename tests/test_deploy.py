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
    for svc in comp["services"].values():
        cmd = svc["command"]
        assert cmd[0] in SUBCOMMANDS
        if "--rig" in cmd:
            assert (DEPLOY.parent / cmd[cmd.index("--rig") + 1]).exists()
