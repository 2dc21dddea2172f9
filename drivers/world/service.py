"""The world service: one simulated world for every sim backend of a multi-process run.

Keys ``roomhear/<robot>/sim/<verb>``: ``move``, ``set_arms``, ``state``, ``render``, ``truth``, ``world``.
The payloads are internal to the simulator (docs/protocol.md lists them); only
sim backends and reports use them.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Callable
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from roomhear_svc.contracts.messages import MAX_AVERAGES, MAX_STEP_M, NDArray, raw
from roomhear_svc.transport import Answer, RemoteError, Service
from sim.acoustics import RenderTooLong
from sim.room_loop import RoomLoopProcess, retune_from
from sim.world import World

SETPOINT_SLACK = 1e-3  # a CAN wheel segment arrives through float32 setpoints, a hair over the limit
SIM_MAX_STEP_M = MAX_STEP_M + SETPOINT_SLACK
SIM_MAX_TURN_RAD = 2 * math.pi + SETPOINT_SLACK  # the turn back after a drive: dtheta minus the facing turn


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class SimMove(_Strict):
    """One segment of the base's motion, with base/move's limits: the world moves a robot only as
    far as its driver could (a step of at most 0.5 m; a turn on the spot of at most one turn, as
    the turn-drive-turn of a move splits its dtheta), whoever asks. A CAN segment's float32
    setpoints may pass the limit by a hair (``SETPOINT_SLACK``)."""

    dx_m: float = Field(ge=-SIM_MAX_STEP_M, le=SIM_MAX_STEP_M)
    dy_m: float = Field(ge=-SIM_MAX_STEP_M, le=SIM_MAX_STEP_M)
    dtheta_rad: float = Field(ge=-SIM_MAX_TURN_RAD, le=SIM_MAX_TURN_RAD)

    @model_validator(mode="after")
    def _step(self) -> SimMove:
        if math.hypot(self.dx_m, self.dy_m) > SIM_MAX_STEP_M:
            raise ValueError(f"dx_m: the step length hypot(dx_m, dy_m) must be at most {MAX_STEP_M} m")
        return self


class SimArms(_Strict):
    rotation_rad: float = Field(ge=-7.0, le=7.0)
    extensions_m: list[float] = Field(min_length=4, max_length=4)


class SimRender(_Strict):
    duration_s: float = Field(gt=0, le=2.0)
    sweeps: int = Field(1, ge=1, le=MAX_AVERAGES)


def serve_world(
    session: Any, robot: str, world: World, card: RoomLoopProcess | None = None, options: dict[str, Any] | None = None
) -> Service:
    """``card``: the room in the loop of a simulated sound card, told of every move before it is answered.
    ``options``: what the world was made from (``--world``), served at ``sim/world`` so that a client
    joining a running robot plans for the world it runs, not for one its own defaults describe."""
    svc = Service(session, robot, "sim")
    lock = threading.Lock()  # one truth: the world's verbs run one at a time

    def moved() -> None:
        if card is not None:
            retune_from(card, world)

    def move(p: bytes) -> bytes:
        d = SimMove.model_validate_json(p)
        with lock:
            out = world.move(d.dx_m, d.dy_m, d.dtheta_rad)
            moved()
        return json.dumps(
            {"travelled_m": out.travelled_m, "contact": out.contact, "odometry": out.odometry.tolist()}
        ).encode()

    def set_arms(p: bytes) -> bytes:
        d = SimArms.model_validate_json(p)
        with lock:
            ok = world.set_arms(d.rotation_rad, np.asarray(d.extensions_m, dtype=float))
            moved()
            rot, ext = world.arms_state()
        return json.dumps({"ok": ok, "rotation_rad": rot, "extensions_m": ext.tolist()}).encode()

    def state(_: bytes) -> bytes:
        with lock:
            rot, ext = world.arms_state()
            return json.dumps(
                {
                    "rotation_rad": rot,
                    "extensions_m": ext.tolist(),
                    "odometry": world.odometry_pose().tolist(),
                    "fs_hz": world.fs_hz,
                    "frame_id": world.frame_id,
                }
            ).encode()

    def render(p: bytes) -> Answer:
        d = SimRender.model_validate_json(p)
        with lock:
            try:
                r = world.render_measurement(d.duration_s, d.sweeps)
            except RenderTooLong as exc:  # refused before anything was allocated
                raise RemoteError("invalid_request", str(exc).split(": ", 1)[1], "duration_s") from None
        head = json.dumps(
            {
                "rirs": NDArray.of(r.rirs, inline=False).model_dump(),
                "peak": r.direct_peak.tolist(),
                "rotation_rad": r.rotation_rad,
                "extensions_m": r.extensions_m.tolist(),
                "noise_keys": r.noise_keys,
            }
        ).encode()
        return Answer(head, raw(r.rirs))

    def truth(_: bytes) -> bytes:
        with lock:
            return json.dumps(world.truth()).encode()

    made_of = json.dumps(options or {}).encode()

    def world_options(_: bytes) -> bytes:
        return made_of

    # move, set_arms and render change the world (render: its sweep count, which seeds the noise).
    verbs: dict[str, Callable[[bytes], bytes | Answer]] = dict(move=move, set_arms=set_arms, state=state)
    verbs |= {"render": render, "truth": truth, "world": world_options}
    for verb, h in verbs.items():
        svc.serve(verb, h, command=verb in ("move", "set_arms", "render"))
    svc.alive()
    return svc


def main(argv: list[str] | None = None) -> int:
    """``roomhear world --robot R --connect EP --world JSON``: the simulated world as a service.

    ``--mode peer --listen EP`` as the rig's drivers (``roomhear up`` passes the rig's):
    the world answers every sweep, so it links directly with the peers that ask.
    ``--audio-card JSON`` (a rig's ``[sim_audio]``, from ``roomhear up``): the world also
    runs a private audio server in ``folder`` and the room in the loop on it.
    """
    import argparse
    import contextlib
    import logging
    import signal

    from roomhear_svc import transport
    from sim.audio_server import AudioServerError
    from sim.room_loop import LoopOptions, simulated_card
    from sim.world import create

    ap = argparse.ArgumentParser(prog="roomhear world")
    ap.add_argument("--robot", default="rh1")
    ap.add_argument("--connect", action="append", required=True)
    ap.add_argument("--world", required=True, help="world options as JSON (room, start, heading_deg, seed, engine)")
    ap.add_argument("--mode", choices=["client", "peer"], default="client")
    ap.add_argument("--listen", action="append", default=[], help="a peer's own endpoint (tcp/127.0.0.1:0: any port)")
    ap.add_argument("--tls-dir", help="connect with the world's certificate from this folder (make-certs.sh's)")
    ap.add_argument("--audio-card", help="a simulated sound card as JSON: folder and the room loop's options")
    args = ap.parse_args(argv)
    options = json.loads(args.world)
    world = create(options)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with contextlib.ExitStack() as stack:
        card = None
        if args.audio_card:
            opts = json.loads(args.audio_card)
            folder, loop = opts.pop("folder"), LoopOptions(**opts, seed=world.config.seed)
            try:
                _, card = stack.enter_context(simulated_card(world, folder, loop))
            except AudioServerError as exc:
                logging.getLogger("roomhear.world").error("%s", exc)  # up reports the world's exit
                return 2
        tls = transport.Tls.of(args.tls_dir, "world")
        cfg = transport.config(args.mode, args.connect, args.listen, wait=True, tls=tls)
        s = stack.enter_context(transport.session(cfg))
        svc = serve_world(s, args.robot, world, card, options)
        stop.wait()
        svc.close()
    return 0
