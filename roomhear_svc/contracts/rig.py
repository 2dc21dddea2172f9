"""Rig files (TOML): which backend drives each part, how to reach Zenoh, where the map lives.

The same code validates a rig file for ``roomhear up``, each driver and the
planner, and the tests load every file under ``deploy/rigs`` through it.
"""

from __future__ import annotations

import hashlib
import os
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator


class RigError(ValueError):
    pass


class ZenohSection(BaseModel):
    model_config = ConfigDict(extra="forbid")
    mode: str = Field("client", pattern="^(client|peer)$")
    connect: list[str] = ["tcp/127.0.0.1:7447"]
    listen: list[str] = []
    config_file: str | None = Field(None, description="a zenoh JSON5 config merged first (TLS, access control)")
    tls_dir: str | None = Field(
        None,
        description="deploy/zenoh/make-certs.sh's folder: each service connects with its own role's certificate "
        "(base, arms, audio, planner, world); mode must be client, so that the router's ACL sees every message",
    )
    router_config: str | None = Field(
        None, description="the config of `roomhear up`'s own router (deploy/zenoh/router-tls-acl.json5)"
    )

    @model_validator(mode="after")
    def _tls_client(self) -> ZenohSection:
        if self.tls_dir is not None and self.mode != "client":
            raise ValueError('tls_dir: needs mode = "client" (peers link directly, past the router\'s ACL)')
        return self

    @field_validator("connect", "listen")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        for e in v:
            if e.split("/", 1)[0] not in ("tcp", "tls", "udp", "quic", "unixsock-stream") or "/" not in e:
                raise ValueError(f"endpoint {e!r} must look like tcp/127.0.0.1:7447")
        return v


class DriverSection(BaseModel):
    """``backend`` names an entry point; every other key is that backend's option."""

    model_config = ConfigDict(extra="allow")
    backend: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    state_rate_hz: float = Field(10.0, gt=0, le=200)
    max_attempts: int = Field(3, ge=1, le=10, description="audio: tries of a measurement whose recording is faulty")

    @property
    def options(self) -> dict[str, Any]:
        return dict(self.model_extra or {})


class PlannerSection(BaseModel):
    model_config = ConfigDict(extra="forbid")
    db: str | None = Field(None, description="map database (default: the robot's state folder, ``state_dir``)")
    driver_timeout_s: float = Field(30.0, gt=0, le=3600)
    pause_timeout_s: float = Field(600.0, gt=0, le=86400, description="how long a mission waits for a lost driver")
    resume: bool = Field(True, description="resume an unfinished mission when the planner starts")


class SimAudioSection(BaseModel):
    """A simulated sound card behind a real audio backend (``sounddevice``): ``roomhear up`` starts a
    private audio server with the card's virtual devices and the room in the loop, and stops them."""

    model_config = ConfigDict(extra="forbid")
    server: Literal["pulseaudio"] = "pulseaudio"
    block_frames: int = Field(512, ge=64, le=8192, description="the room in the loop's block, samples")
    rir_length_s: float = Field(0.5, ge=0.05, le=2.0, description="how much of each RIR the room plays")


class RigConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    robot: str = Field("rh1", pattern=r"^[A-Za-z0-9_-]{1,64}$")
    zenoh: ZenohSection = ZenohSection()
    base: DriverSection
    arms: DriverSection
    audio: DriverSection
    planner: PlannerSection = PlannerSection()
    sim_audio: SimAudioSection | None = Field(None, description="a simulated sound card (deploy/rigs/sim-audio.toml)")


def state_dir(robot: str) -> Path:
    """A robot's own state folder: ``$XDG_STATE_HOME/roomhear/<robot>/``, else
    ``~/.local/state/roomhear/<robot>/``; never the working folder, which two runs may share."""
    root = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(root) / "roomhear" / robot


def planner_db(rig: RigConfig, override: str | None = None) -> str:
    """The planner's database: ``--db``, else the rig file's ``planner.db``, else the state folder's."""
    path = override or rig.planner.db
    if path:
        return path
    d = state_dir(rig.robot)
    d.mkdir(parents=True, exist_ok=True)
    return str(d / "map.sqlite")


def rig_id(rig: RigConfig) -> str:
    """The rig file's content, hashed: a mission resumes only on the rig it started on."""
    return hashlib.sha256(rig.model_dump_json().encode()).hexdigest()[:24]


def _describe(exc: ValidationError) -> str:
    e = exc.errors()[0]
    where = ".".join(str(p) for p in e.get("loc", ()))
    return f"{where}: {e.get('msg')}"


def parse_rig(data: dict[str, Any], check_backends: bool = True) -> RigConfig:
    try:
        rig = RigConfig.model_validate(data)
    except ValidationError as exc:
        raise RigError(_describe(exc)) from exc
    if check_backends:
        from roomhear_svc.registry import available

        for kind in ("base", "arms", "audio"):
            name = getattr(rig, kind).backend
            have = available(kind)
            if name not in have:
                raise RigError(f"{kind}.backend: no {kind} backend named {name!r} (installed: {', '.join(have)})")
    return rig


def load_rig(path: str | Path, check_backends: bool = True) -> RigConfig:
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise RigError(f"--rig: cannot read {path}: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise RigError(f"--rig: {path} is not valid TOML: {exc}") from exc
    return parse_rig(data, check_backends)
