"""The ``roomhear`` command line."""

from __future__ import annotations

import argparse
import json
import logging
import math
import re
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


class CliError(ValueError):
    pass


class HelpWithDefaults(argparse.HelpFormatter):
    """Every option's help ends with its default, unless it says it already (argparse shows choices)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        plain = action.default in (None, False, argparse.SUPPRESS) or not action.option_strings
        if plain or "default" in text.lower() or isinstance(action, argparse._HelpAction):
            return text
        return f"{text} (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """roomhear's parsers (the sub-commands' too): defaults in the help."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpWithDefaults)
        super().__init__(*args, **kwargs)


def _negative_values(argv: list[str]) -> list[str]:
    """``--room -6x5x3`` as ``--room=-6x5x3``: argparse reads a value that starts with '-' as an
    option and says only "expected one argument"; joined, the value reaches its own check, which
    says what is wrong with it."""
    out: list[str] = []
    for tok in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and re.match(r"^-[0-9.]", tok):
            out[-1] = f"{out[-1]}={tok}"
        else:
            out.append(tok)
    return out


def _parse_room(args: argparse.Namespace) -> dict[str, Any]:
    if args.room and args.room_file:
        raise CliError("--room and --room-file: give one, not both")
    if args.room_file:
        try:
            loaded: dict[str, Any] = json.loads(Path(args.room_file).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise CliError(f"--room-file: cannot read {args.room_file}: {exc}") from exc
        return loaded
    spec = args.room or "6x5"
    try:
        dims = [float(v) for v in spec.lower().split("x")]
        if len(dims) not in (2, 3):
            raise ValueError(spec)
    except ValueError as exc:
        raise CliError(
            f"--room: expected WIDTHxDEPTH (the flat world) or WIDTHxDEPTHxHEIGHT in metres such as 6x5x3, got {spec!r}"
        ) from exc
    w, h = dims[0], dims[1]
    if not (0.5 < w <= 100 and 0.5 < h <= 100):
        raise CliError(f"--room: sides must be in (0.5, 100] m, got {spec!r}")
    data: dict[str, Any] = {"corners": [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]]}
    if len(dims) == 3:
        if not 1.0 <= dims[2] <= 20.0:
            raise CliError(f"--room: the height must be in [1, 20] m, got {spec!r}")
        data["height"] = dims[2]
    if args.rt60 is not None:
        data["rt60"] = args.rt60
    return data


def _parse_xy(text: str | None, name: str) -> list[float] | None:
    if text is None:
        return None
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise CliError(f"{name}: expected X,Y in metres, got {text!r}") from exc
    if not (math.isfinite(x) and math.isfinite(y)):
        raise CliError(f"{name}: coordinates must be finite")
    return [x, y]


PLANNER_HELP = "the planner: paper (the paper's, as written) or fast (ours), or one a plugin installs"
CLOSURE_HELP = (
    "when a closed polygon is a success: evidence (default: every corner shown reached by both its walls), walls "
    "(that, and every wall heard along its edge, no stretch over 1 m unheard) or paper (planner paper only: "
    "Theorem 1 alone, the paper's rule as written; unsafe in a room that is not convex)"
)


def add_world_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("simulated world")
    g.add_argument(
        "--room", help="WIDTHxDEPTH (the flat world) or WIDTHxDEPTHxHEIGHT (a 3D room), metres (default 6x5)"
    )
    g.add_argument("--room-file", help='JSON {"corners": [[x, y], ...], "rt60"?, "height"?, "materials"?}')
    g.add_argument("--mic-height", type=float, default=None, help="microphone plane above the floor, m (default 0.5)")
    g.add_argument(
        "--fs", type=float, default=None, help="sample rate, Hz: 44100, 48000, 88200, 96000 or 192000 (default 96000)"
    )
    g.add_argument("--rt60", type=float, default=None, help="reverberation time, s (default 0.8)")
    g.add_argument("--start", help="start X,Y in the room frame, m (default: random)")
    g.add_argument("--heading", type=float, default=None, help="start heading, degrees (default: random)")
    g.add_argument("--seed", type=int, default=0, help="seed of every random choice (default 0)")
    g.add_argument("--snr", type=float, default=None, help="direct-path peak to noise RMS, dB (default: no noise)")
    g.add_argument(
        "--fidelity", choices=["rir", "sweep"], help="simulate the sweep, or hand the RIRs on (default sweep)"
    )
    g.add_argument("--engine", choices=["fast", "pra"], help="the renderer, ours or pyroomacoustics (default fast)")
    g.add_argument("--odometry-error", type=float, default=None, help="odometry distance error, fraction (1-sigma)")
    g.add_argument("--heading-drift", type=float, default=None, help="odometry heading drift, degrees per metre")
    g.add_argument("--mic-error", type=float, default=None, help="microphone mounting error, metres (uniform)")
    g.add_argument("--c-true", type=float, default=None, help="the air's real speed of sound, m/s")
    g.add_argument("--loudspeaker", help=TRANSDUCER_HELP.format(what="the loudspeaker's"))
    g.add_argument("--microphones", help=TRANSDUCER_HELP.format(what="the four capsules'"))


SCENARIO_HELP = (
    "fixed, random, polygon, noisy, lshape, floorplan (the flat world) or the same with 3d; real3d, furnished3d"
)
TRANSDUCER_HELP = (
    "{what} response: ideal (default), a measured impulse response (FILE.npz of ir and fs) or a JSON "
    'model such as \'{{"model": {{"band_hz": [120, 12000], "resonance_hz": 2500}}}}\' (docs/acoustics.md)'
)


def _parse_transducer(text: str, option: str) -> Any:
    """What ``--loudspeaker`` / ``--microphones`` name, as the world's spec; the world checks the model's
    fields and the file, naming them."""
    text = text.strip()
    if text == "ideal":
        return "ideal"
    if text.startswith(("{", "[")):
        try:
            return json.loads(text)
        except json.JSONDecodeError as exc:
            raise CliError(f"{option}: not JSON ({exc})") from None
    if text.endswith(".npz"):
        return {"file": text}
    raise CliError(f'{option}: ideal, FILE.npz or a JSON object such as {{"model": {{...}}}}, got {text!r}')


def world_options(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, Any]]:
    for opt in ("rt60", "snr", "odometry_error", "heading_drift", "mic_error", "c_true"):
        v = getattr(args, opt, None)
        if v is not None and not math.isfinite(v):
            raise CliError(f"--{opt.replace('_', '-')}: a finite number, got {v:g}")
    world: dict[str, Any] = {"room": _parse_room(args), "seed": args.seed, "engine": args.engine or "fast"}
    mh = getattr(args, "mic_height", None)
    if mh is not None:
        if not (math.isfinite(mh) and 0.05 <= mh <= 19.95):
            raise CliError(f"--mic-height: must be in [0.05, 19.95] m above the floor, got {mh}")
        height = world["room"].get("height")
        if height is None:
            raise CliError("--mic-height: only a room with a height has a floor (give --room WxDxH or a height)")
        if isinstance(height, (int, float)) and not 0.05 <= mh <= height - 0.05:
            raise CliError(
                f"--mic-height: must lie inside the room's height, in [0.05, {height - 0.05:g}] m, got {mh:g}"
            )
        world["mic_height_m"] = mh
    fs = getattr(args, "fs", None)
    if fs is not None:
        if fs not in (44_100.0, 48_000.0, 88_200.0, 96_000.0, 192_000.0):
            raise CliError(f"--fs: one of 44100, 48000, 88200, 96000, 192000 Hz, got {fs:g}")
        world["fs_hz"] = fs
    if args.start is not None:
        world["start"] = _parse_xy(args.start, "--start")
    if args.heading is not None:
        if not math.isfinite(args.heading):
            raise CliError(f"--heading: a finite angle in degrees, got {args.heading:g}")
        world["heading_deg"] = args.heading
    for opt, key, scale in (
        ("odometry_error", "odometry_error_frac", 1.0),
        ("heading_drift", "odometry_heading_error_rad_per_m", math.pi / 180),
        ("mic_error", "mic_position_error_m", 1.0),
        ("c_true", "c_true_m_s", 1.0),
    ):
        if getattr(args, opt, None) is not None:
            world[key] = getattr(args, opt) * scale
    for opt in ("loudspeaker", "microphones"):
        if getattr(args, opt, None) is not None:
            world[opt] = _parse_transducer(getattr(args, opt), f"--{opt}")
    audio: dict[str, Any] = {"fidelity": args.fidelity or "sweep", "snr_db": args.snr}
    return world, audio


def cmd_measure(args: argparse.Namespace) -> int:
    """One stop: set the arms, emit a sweep, deconvolve, pick TOAs, compare with the simulator's truth."""
    from roomhear_svc.contracts.messages import ArmsSet, MeasureRequest
    from roomhear_svc.estimation.toa import direct_index, pick
    from roomhear_svc.inprocess import sim_rig

    wopts, aopts = world_options(args)
    rig = sim_rig(wopts, aopts)
    st = rig.arms.set(ArmsSet(rotation_rad=math.radians(args.rotation), extensions_m=[args.extension] * 4))
    if not st.ok:
        raise CliError(f"--extension: {st.detail}")
    meas = rig.audio.measure(MeasureRequest(rir_length_s=args.rir_length))
    c = rig.world.room.c
    fs = meas.fs_hz
    truth_mics = rig.world.mic_positions()
    images = rig.world.image_sources(max_order=2)
    pose = rig.world.pose
    print(
        f"room {rig.world.room.corners.tolist()}  robot at ({pose[0]:.3f}, {pose[1]:.3f}) m, "
        f"heading {math.degrees(pose[2]):.1f} deg; fs {fs:.0f} Hz; fidelity {args.fidelity or 'sweep'}"
    )
    picked, truth = [], []
    for m in range(meas.rirs.shape[0]):
        arr = pick(meas.rirs[m], fs, max_peaks=args.peaks)
        expected = float(np.linalg.norm(meas.mics_m[m])) / c
        d = direct_index(arr, expected, 2e-4)
        true_m = sorted(
            (float(np.linalg.norm(im.position - truth_mics[m])) / c, im.order) for im in images if im.visible[m]
        )
        picked.append(arr.toa_s)
        truth.append(true_m)
        print(
            f"mic {m + 1}: {arr.toa_s.size} peaks; direct path "
            + (
                f"{arr.toa_s[d] * 1e3:.4f} ms (true {true_m[0][0] * 1e3:.4f} ms, "
                f"error {(arr.toa_s[d] - true_m[0][0]) * fs:+.3f} samples)"
                if d is not None
                else "not found"
            )
        )
        for toa, order in true_m[1:]:
            if order != 1 or toa > args.rir_length:
                continue
            k = int(np.argmin(np.abs(arr.toa_s - toa))) if arr.toa_s.size else None
            got = (
                "missed"
                if k is None or abs(arr.toa_s[k] - toa) > 2e-4
                else f"picked {arr.toa_s[k] * 1e3:8.4f} ms, error {(arr.toa_s[k] - toa) * fs:+.3f} samples"
            )
            print(f"    first-order echo, true {toa * 1e3:8.4f} ms: {got}")
    if args.plot:
        from roomhear_svc.plots import plot_rirs

        plot_rirs(args.plot, meas.rirs, fs, picked, truth, title=f"roomhear measure (seed {args.seed})")
        print(f"wrote {args.plot}")
    return 0


def _outcome(res: dict[str, Any]) -> str:
    """A success the closure did not verify says so where it is read: closure evidence shows the corners,
    not every wall along its edge (a side room off a wall's middle may be missing)."""
    if not res["success"]:
        return "FAILED"
    if res.get("verified") is False:
        return "success, unverified (every corner shown, not every wall heard along its edge: --closure walls)"
    return "success"


def _summary(res: dict[str, Any]) -> str:
    lines = [
        f"{_outcome(res)}: {res['reason']}",
        f"stops {res['stops']}, sweeps {res['measurements']}, path {res['path_length_m']:.2f} m, "
        f"rig time {res['rig_time_s'] / 60:.1f} min, compute {res['compute_time_s']:.1f} s",
    ]
    if res["dimensions"]:
        lines.append("sides (m): " + ", ".join(f"{d:.4f}" for d in res["dimensions"]))
        lines.append(f"area {res['area_m2']:.4f} m^2")
    if res.get("height_m") is not None:
        lines.append(
            f"height {res['height_m']:.4f} m (scatter {res['height_spread_m'] * 100:.3f} cm), microphone plane "
            f"{res['mic_height_m']:.4f} m above the floor"
        )
    err = res.get("errors")
    if err and err.get("side_error_m"):
        height = f", height error {err['height_cm']:.3f} cm" if err.get("height_cm") is not None else ""
        lines.append(
            f"against the truth: {err['walls_found']} of {err['walls_true']} walls, max side error "
            f"{err['max_side_error_m'] * 100:.3f} cm, max corner error {err['max_corner_error_m'] * 100:.3f} cm"
            + height
        )
    return "\n".join(lines)


class ProgressLines:
    """A mission's progress as a person reads it: one line per stop, and one per change of status
    (paused, resumed, ended); the planner publishes after every move too, which is news to a
    recorder, not to a terminal. ``as_json``: every publication as it came (for scripts)."""

    def __init__(self, as_json: bool = False) -> None:
        self.as_json = as_json
        self._last: tuple[int, str, str | None] | None = None

    def __call__(self, text: str) -> None:
        if self.as_json or not text.startswith("{"):
            print(text if self.as_json or text.startswith("{") else f"roomhear: {text}", flush=True)
            return
        try:
            p = json.loads(text)
            key = (int(p["stops"]), str(p["status"]), p.get("paused_reason"))
        except (ValueError, KeyError, TypeError):
            return
        if key == self._last:
            return
        self._last = key
        bar = "#" * min(p["walls"], 12)
        state = p["status"] + (f" ({p['paused_reason']})" if p.get("paused_reason") else "")
        print(
            f"stop {p['stops']:3d}  walls {p['walls']:2d} [{bar:<12}]  sweeps {p['measurements']:4d}  "
            f"rig time {p.get('rig_time_s', 0.0) / 60:5.1f} min  {state}",
            flush=True,
        )


def _remote_mission(endpoint: str, robot: str, cfg: Any, as_json: bool = False) -> dict[str, Any]:
    """``roomhear mission --connect``: the mission through the services, its progress printed."""
    from roomhear_svc.client import ClientError, run

    try:
        return run(endpoint, cfg, robot, ProgressLines(as_json))
    except ClientError as exc:
        raise CliError(str(exc)) from None


# World options and the world's keys they set: what a client of a running robot may not change.
WORLD_KEYS = {
    "room": "room",
    "room_file": "room",
    "rt60": "room",
    "mic_height": "mic_height_m",
    "fs": "fs_hz",
    "start": "start",
    "heading": "heading_deg",
    "odometry_error": "odometry_error_frac",
    "heading_drift": "odometry_heading_error_rad_per_m",
    "mic_error": "mic_position_error_m",
    "c_true": "c_true_m_s",
    "engine": "engine",
    "loudspeaker": "loudspeaker",
    "microphones": "microphones",
}
AUDIO_OPTIONS = ("snr", "fidelity")  # the audio driver's, also set by up
WORLD_DEFAULTS: dict[str, Any] = {
    "mic_height_m": 0.5,
    "fs_hz": 96_000.0,
    "engine": "fast",
    "loudspeaker": "ideal",
    "microphones": "ideal",
}  # sim.world's


def joined_world(args: argparse.Namespace, running: dict[str, Any]) -> dict[str, Any]:
    """The world a mission through running services plans for: the running one.

    A world option typed beside ``--connect`` must agree with it (the robot is where it is and the
    room is the room): one that contradicts it is refused, naming both, rather than planning a flat
    mission in a 3D room as a client's own defaults would.
    """
    typed = [o for o in (*WORLD_KEYS, *AUDIO_OPTIONS) if getattr(args, o, None) is not None]
    if not typed:
        return running
    flag = "--" + typed[0].replace("_", "-")
    if typed[0] in AUDIO_OPTIONS:
        raise CliError(f"{flag}: the running robot's audio driver has its own; give it to `roomhear up`, not here")
    mine, _ = world_options(args)
    for o in typed:
        k = WORLD_KEYS[o]
        theirs = running.get(k, WORLD_DEFAULTS.get(k))
        if k in mine and mine[k] != theirs:
            raise CliError(
                f"--{o.replace('_', '-')}: the running robot's world has {k} {theirs!r}, not {mine[k]!r}; "
                "a mission through running services takes their world (leave the option out, or restart "
                "`roomhear up` with it)"
            )
    return running


def cmd_mission(args: argparse.Namespace) -> int:
    """A whole mission: in one process on the sim backends, or through the services at --connect."""
    from roomhear_svc.config import MissionConfig, world_spec

    if args.record and args.connect:
        raise CliError("--record: records a mission in one process (beside running services: not yet)")
    if args.connect:
        from roomhear_svc.client import RobotClient

        with RobotClient(args.connect, args.robot) as robot:
            running = robot.world()
        # a real rig has no world to ask: the options typed describe the room (its height, the array's)
        wopts = joined_world(args, running) if running is not None else world_options(args)[0]
    else:
        wopts, aopts = world_options(args)
    cfg = MissionConfig(
        planner=args.planner, seed=args.seed, max_stops=args.max_stops, closure=args.closure, **world_spec(wopts)
    )
    if args.connect:
        res = _remote_mission(args.connect, args.robot, cfg, args.json)
    else:
        from roomhear_svc.inprocess import sim_rig
        from roomhear_svc.mission import run_mission

        rig = sim_rig(wopts, aopts)
        if args.record:
            from roomhear_svc.ros2.bag import BagRecorder

            with BagRecorder(args.record, cfg, rirs=args.rirs == "on") as rec:
                base, arms, audio = rec.wrap(rig.base, rig.arms, rig.audio)
                res = run_mission(
                    base, arms, audio, cfg, truth=rig.world.truth(), progress=rec.progress, observer=rec.observer
                )
            print(f"recorded {args.record}")
        else:
            res = run_mission(rig.base, rig.arms, rig.audio, cfg, truth=rig.world.truth(), progress=print)
    print(_summary(res))
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=1))
        print(f"wrote {args.out}")
    if args.plot:
        from roomhear_svc.plots import plot_map

        plot_map(args.plot, res, title=f"roomhear mission: planner {args.planner}, seed {args.seed}")
        print(f"wrote {args.plot}")
    return exit_code(res)


def exit_code(res: dict[str, Any]) -> int:
    """0 a success, 130 a mission cancelled (as a Ctrl-C'd command's), 1 any other failure."""
    from roomhear_svc.contracts.status import CANCELLED_REASON

    return 0 if res["success"] else 130 if res["reason"] == CANCELLED_REASON else 1


def _stop_on_signals() -> threading.Event:
    """An event set by Ctrl-C or SIGTERM: what a long-running command waits on to end cleanly."""
    import signal

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def _viz(module: str) -> Any:
    """A module of ``roomhear_svc.ros2``, or a clear error when the ``viz`` extra is not installed."""
    import importlib

    try:
        return importlib.import_module(f"roomhear_svc.ros2.{module}")
    except ModuleNotFoundError as exc:
        raise CliError(f"{exc.name} is not installed: pip install '.[viz]' (docs/ros2.md)") from None


def cmd_replay(args: argparse.Namespace) -> int:
    """A recorded mission re-run on its recording: the estimation and the planner, no driver."""
    from roomhear_svc.config import MissionConfig
    from roomhear_svc.mission import run_mission
    from roomhear_svc.ros2.bag import Recording, ReplayDiverged

    if args.serve is not None:
        return _serve_recording(args)
    if not args.reanalyse:
        raise CliError("replay: say what to do with the recording (--reanalyse, or --serve PORT)")
    rec = Recording(args.dir)
    cfg = MissionConfig.model_validate(rec.config | ({"planner": args.planner} if args.planner else {}))
    base, arms, audio = rec.backends()
    try:
        res = run_mission(base, arms, audio, cfg, progress=print)
    except ReplayDiverged as exc:
        raise CliError(f"{exc} (re-analysis follows the recorded path only as long as the planner does)") from None
    print(_summary(res))
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=1))
        print(f"wrote {args.out}")
    return 0 if res["success"] else 1


def _serve_recording(args: argparse.Namespace) -> int:
    """``replay --serve``: the recording played to the live view's server, then held until Ctrl-C."""
    LiveView = _viz("live").LiveView
    if not 0 <= args.serve <= 65535:
        raise CliError(f"--serve: a port in [0, 65535], got {args.serve}")
    if args.speed < 0:
        raise CliError(f"--speed: must be >= 0 (0: at once), got {args.speed}")
    if not (Path(args.dir) / "metadata.yaml").exists():
        raise CliError(f"replay: {args.dir} is not a rosbag2 recording (no metadata.yaml)")
    stop = _stop_on_signals()
    with LiveView(None, "replay", port=args.serve) as view:
        print(f"roomhear replay: serving {args.dir} on ws://127.0.0.1:{view.port}")
        sent = view.play(args.dir, args.speed, stop)
        print(f"roomhear replay: {sent} messages played; the last map stays up until Ctrl-C")
        stop.wait()
    return 0


def cmd_urdf(args: argparse.Namespace) -> int:
    """The rig as a URDF, its joints those of ``/joint_states`` (docs/ros2.md)."""
    from roomhear_svc.ros2.urdf import rig_urdf

    if not 0.05 <= args.mic_height <= 3.0:
        raise CliError(f"--mic-height: must be in [0.05, 3] m, got {args.mic_height}")
    text = rig_urdf(args.mic_height)
    if args.out:
        Path(args.out).write_text(text)
        print(f"wrote {args.out}")
    else:
        print(text, end="")
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    """A Foxglove WebSocket server streaming the robot at ``--connect`` while it runs (docs/ros2.md)."""
    from roomhear_svc import transport

    LiveView = _viz("live").LiveView
    if not 0 <= args.port <= 65535:
        raise CliError(f"--port: must be in [0, 65535], got {args.port}")
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    stop = _stop_on_signals()
    with (
        transport.session(transport.config("client", [args.connect])) as s,
        LiveView(s, args.robot, port=args.port) as v,
    ):
        print(f"roomhear view: ws://127.0.0.1:{v.port} (Foxglove or Lichtblick; layout deploy/foxglove/roomhear.json)")
        stop.wait()
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    """The robot at ``--connect`` heard into a rosbag2 directory until Ctrl-C, or its mission's end."""
    from roomhear_svc import transport

    ServiceRecorder = _viz("live").ServiceRecorder

    if Path(args.out).exists():
        raise CliError(f"--out: {args.out} exists; a recording is never written over (give a new folder)")
    stop = _stop_on_signals()
    with transport.session(transport.config("client", [args.connect])) as s:
        with ServiceRecorder(s, args.robot, args.out, rirs=args.rirs == "on") as rec:
            print(f"roomhear record: recording {args.robot} into {args.out}")
            while not stop.wait(0.2):
                if args.until_end and rec.tap.ended.is_set():
                    break
        print(f"roomhear record: wrote {args.out} ({rec.tap.rirs_heard} measurements' RIRs)")
    return 0


def cmd_ros2_bridge(args: argparse.Namespace) -> int:
    """The robot at ``--connect`` published on the ROS 2 Zenoh network at ``--ros-connect`` (docs/ros2.md)."""
    from roomhear_svc import transport

    bridge_mod, Tap = _viz("bridge"), _viz("live").Tap
    DISTROS, Ros2Bridge, ros_config = bridge_mod.DISTROS, bridge_mod.Ros2Bridge, bridge_mod.ros_config

    if args.distro not in DISTROS:
        raise CliError(f"--distro: one of {', '.join(DISTROS)}, got {args.distro!r}")
    if not 0 <= args.domain <= 232:
        raise CliError(f"--domain: ROS_DOMAIN_ID must be in [0, 232], got {args.domain}")
    if args.ros_connect == args.connect:
        raise CliError("--ros-connect: give the ROS 2 network's router, not the robot's (--connect)")
    stop = _stop_on_signals()
    with (
        transport.session(transport.config("client", [args.connect])) as robot,
        transport.session(ros_config(args.ros_connect)) as ros,
    ):
        bridge = Ros2Bridge(ros, args.domain, args.distro)
        tap = Tap(robot, args.robot, bridge.emit)
        print(
            f"roomhear ros2-bridge: {args.robot} on ROS 2 domain {args.domain} ({args.distro}) via {args.ros_connect}"
        )
        stop.wait()
        tap.close()
        bridge.close()
    return 0


def cmd_locate(args: argparse.Namespace) -> int:
    """Single-stop estimation from recorded RIRs (roomhear.locate/2)."""
    from roomhear_svc.locate import load_npz, locate

    data = load_npz(args.rirs)
    out = locate(**data)
    text = json.dumps(out, indent=1)
    if args.out:
        Path(args.out).write_text(text)
        if "planes" in out:
            resolved = sum(p["resolved"] for p in out["planes"])
            print(f"wrote {args.out}: {len(out['planes'])} planes ({resolved} resolved)")
        else:
            print(f"wrote {args.out}: {len(out['walls'])} walls, {len(out['image_sources'])} image sources")
    else:
        print(text)
    return 0


def cmd_up(args: argparse.Namespace) -> int:
    from roomhear_svc.contracts.rig import load_rig
    from roomhear_svc.up import default_rig, up

    logging.basicConfig(level=logging.INFO, format="roomhear up: %(message)s")
    rig_path = args.rig or default_rig()
    rig = load_rig(rig_path)
    wopts, aopts = world_options(args)
    return up(rig_path, rig, args.listen, wopts, aopts, args.db)


def cmd_router(args: argparse.Namespace) -> int:
    """A Zenoh router for a robot (what `roomhear up` hosts in-process), until SIGTERM."""
    from roomhear_svc import transport

    stop = _stop_on_signals()
    cfg = transport.config("router", listen=None if args.config else [args.listen], extra=args.config)
    with transport.session(cfg):
        print(f"roomhear router: listening ({args.config or args.listen})", flush=True)
        stop.wait()
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """The main job: services up on the sim backends, a mission through them, the map printed, a picture."""
    from roomhear_svc import transport
    from roomhear_svc.config import MissionConfig, world_spec
    from roomhear_svc.up import default_rig, running

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    wopts, aopts = world_options(args)
    with running(args.rig or default_rig(), wopts, aopts, str(out / "map.sqlite"), args.listen) as endpoint:
        cfg = MissionConfig(planner=args.planner, seed=args.seed, **world_spec(wopts))
        res = _remote_mission(endpoint, "rh1", cfg, args.json)
        with transport.session(transport.config("client", [endpoint])) as s:
            the_map = json.loads(transport.call(s, "roomhear/rh1/map"))
    print(_summary(res))
    print(
        "map (roomhear/rh1/map): "
        + json.dumps({k: the_map[k] for k in ("mission_id", "status", "corners", "dimensions", "height_m")})
    )
    (out / "mission.json").write_text(json.dumps(res, indent=1))
    (out / "map.json").write_text(json.dumps(the_map, indent=1))
    from roomhear_svc.plots import plot_map

    plot_map(str(out / "map.png"), res, title=f"roomhear: a mission through the services (seed {args.seed})")
    print(f"{out}/ holds:")
    for name, what in OUT_FILES:
        if (out / name).exists():
            print(f"  {out / name}  {what}")
    return exit_code(res)


OUT_FILES = (
    ("mission.json", "the result (roomhear.mission/2: map, figures, errors against the truth)"),
    ("map.json", "the map the planner served (roomhear.map/2)"),
    ("map.png", "the map's picture"),
    ("map.sqlite", "the map database: every mission's map and observations (roomhear up --db serves it)"),
)


def cmd_eval(args: argparse.Namespace) -> int:
    """Monte-Carlo evaluation (roomhear.eval/1)."""
    from roomhear_svc.montecarlo import SCENARIOS, evaluate

    if args.scenario not in SCENARIOS:
        raise CliError(f"--scenario: one of {', '.join(SCENARIOS)}, got {args.scenario!r}")
    if not 1 <= args.trials <= 1_000_000:
        raise CliError(f"--trials: must be in [1, 1000000], got {args.trials}")
    if not 1 <= args.jobs <= 256:
        raise CliError(f"--jobs: must be in [1, 256], got {args.jobs}")
    planners = [p.strip() for p in args.planner.split(",") if p.strip()]
    executor = None
    client = None
    if args.scheduler:
        from distributed import Client

        client = Client(args.scheduler)
        executor = client.get_executor()
    try:
        if args.fs not in (48_000.0, 96_000.0):
            raise CliError(f"--fs: 48000 or 96000 Hz, got {args.fs:g}")
        summary = evaluate(
            args.scenario,
            args.trials,
            planners,
            args.seed,
            args.out,
            args.jobs,
            args.fidelity,
            args.resume,
            executor,
            fs=args.fs,
            closure=args.closure,
        )
    finally:
        if client is not None:
            client.close()
    for p, st in summary["planners"].items():
        de, sp, he = st["dimension_error_cm"], st["stops"], st["height_error_cm"]
        p95 = de["p95"] if de["p95"] is not None else float("nan")
        height = f"; height error p95 {he['p95']:.4f} cm" if he["p95"] is not None else ""
        vs = st.get("verification_stops", {}).get("median")
        verified = f" ({vs:g} of them verifying, median)" if vs is not None else ""
        print(
            f"{p}: success {st['success_rate'] * 100:.1f} % of {st['trials']}; dimension error p95 {p95:.4f} cm"
            f"{height}; stops median {sp['median']}, p95 {sp['p95']}{verified}; "
            f"wrong successes {st['wrong_successes']}"
            + (
                f"; furniture reported as walls {st['furniture_walls']}"
                if args.scenario.startswith("furnished")
                else ""
            )
        )
    print(f"wrote {Path(args.out) / 'summary.json'}, errors.png, steps.png")
    return 0


def cmd_map(args: argparse.Namespace) -> int:
    from roomhear_svc import transport
    from roomhear_svc.contracts import keys

    with transport.session(transport.config("client", [args.connect])) as s:
        print(transport.call(s, keys.map_(args.robot), b"", args.timeout).decode())
    return 0


def cmd_estop(args: argparse.Namespace) -> int:
    """Publish on the estop key: every driver halts and stays halted until ``roomhear rearm``."""
    from roomhear_svc import transport

    with transport.session(transport.config("client", [args.connect])) as s:
        transport.send_estop(s, args.robot)
        time.sleep(0.2)  # let the sample leave before the session closes
    print(f"roomhear: emergency stop sent to {args.robot}")
    return 0


def cmd_cancel(args: argparse.Namespace) -> int:
    """End the running mission (or ``--mission-id``'s): motors stopped, its map kept, result ``cancelled``."""
    from roomhear_svc.client import ClientError, RobotClient

    with RobotClient(args.connect, args.robot, args.timeout) as robot:
        try:
            mid = robot.cancel(args.mission_id)
        except ClientError as exc:
            raise CliError(str(exc)) from None
    print(f"roomhear: mission {mid} cancelled on {args.robot}")
    return 0


def cmd_rearm(args: argparse.Namespace) -> int:
    """Re-arm every driver through the planner (which then resumes a paused mission)."""
    from roomhear_svc import transport
    from roomhear_svc.contracts import keys
    from roomhear_svc.watch import rearm_latest

    with transport.session(transport.config("client", [args.connect])) as s:
        n = rearm_latest(s, keys.verb(args.robot, "planner", "safety"), keys.rearm(args.robot), args.timeout)
    print(f"roomhear: {args.robot} re-armed (emergency stop {n} released)")
    return 0


def cmd_devices(args: argparse.Namespace) -> int:
    """The sound devices sounddevice sees: what a rig's ``[audio] device`` names (docs/hardware.md)."""
    try:
        import sounddevice as sd
    except ModuleNotFoundError:
        raise CliError("sounddevice is not installed: pip install '.[rig]' (docs/hardware.md)") from None
    devices = sd.query_devices()
    if not len(devices):
        print("roomhear devices: no sound device found (docs/hardware.md, 'The audio device')")
        return 1
    print(f"{'index':>5}  {'in':>3}  {'out':>3}  {'rate Hz':>8}  name")
    for d in devices:
        print(
            f"{d['index']:>5}  {d['max_input_channels']:>3}  {d['max_output_channels']:>3}  "
            f"{d['default_samplerate']:>8.0f}  {d['name']}"
        )
    print("a rig needs 4 inputs (the microphones) plus the loopback, and 1 output; device = the name or the index")
    return 0


def cmd_service(args: argparse.Namespace, rest: list[str]) -> int:
    """``driver`` and ``world`` come from the drivers package, found by entry point."""
    from importlib.metadata import entry_points

    for ep in entry_points(group="roomhear.services", name=args.command):
        return int(ep.load()(rest))
    raise CliError(f"{args.command}: no service of that name is installed")


def add_sim_commands(sub: Any) -> None:
    """``measure`` and ``mission``."""
    m = sub.add_parser("measure", help="one simulated stop: sweep, RIRs, picked TOAs against the truth")
    add_world_options(m)
    m.add_argument("--rotation", type=float, default=0.0, help="arm turret rotation, degrees")
    m.add_argument("--extension", type=float, default=0.3, help="microphone extension, m (0.1 to 0.5)")
    m.add_argument("--rir-length", type=float, default=0.06, help="RIR length kept, s")
    m.add_argument("--peaks", type=int, default=20, help="peaks picked per RIR")
    m.add_argument("--plot", help="write a picture of the four RIRs (PNG)")
    m.set_defaults(func=cmd_measure)

    mi = sub.add_parser("mission", help="a whole simulated mission in one process")
    add_world_options(mi)
    mi.add_argument("--planner", default="paper", help=PLANNER_HELP)
    mi.add_argument("--max-stops", type=int, default=200, help="the budget of stops")
    mi.add_argument("--closure", choices=("evidence", "walls", "paper"), default="evidence", help=CLOSURE_HELP)
    mi.add_argument("--out", help="write the result (roomhear.mission/2 JSON)")
    mi.add_argument("--plot", help="write a picture of the map (PNG)")
    mi.add_argument("--connect", help="run through the services at this Zenoh endpoint (see roomhear up)")
    mi.add_argument("--robot", default="rh1", help="the robot's name in the key expressions (roomhear up prints it)")
    mi.add_argument("--record", help="record the mission into this new folder (rosbag2, MCAP; docs/ros2.md)")
    mi.add_argument("--rirs", choices=("on", "off"), default="on", help="record the RIRs (default on)")
    mi.add_argument("--json", action="store_true", help="progress as the planner's JSON lines, not one line a stop")
    mi.set_defaults(func=cmd_mission)


def add_ros2_commands(sub: Any) -> None:
    """``replay``, ``record``, ``view``, ``ros2-bridge`` and ``urdf`` (docs/ros2.md)."""
    rp = sub.add_parser("replay", help="a recorded mission re-run on its recording (docs/ros2.md)")
    rp.add_argument("dir", help="the recording's folder (roomhear mission --record)")
    rp.add_argument("--reanalyse", action="store_true", help="run the estimation and the planner on it")
    rp.add_argument("--planner", help="planner name (default: the recorded mission's)")
    rp.add_argument("--out", help="write the result (roomhear.mission/2 JSON)")
    rp.add_argument("--serve", type=int, metavar="PORT", help="play it to a Foxglove viewer on this port instead")
    rp.add_argument("--speed", type=float, default=1.0, help="with --serve: times the recorded pace (0: at once)")
    rp.set_defaults(func=cmd_replay)

    rc = sub.add_parser("record", help="a running robot's topics into a ROS 2 bag (docs/ros2.md)")
    rc.add_argument("--connect", required=True, help="Zenoh endpoint of the robot's services")
    rc.add_argument("--out", required=True, help="a new folder for the rosbag2 recording")
    rc.add_argument("--robot", default="rh1", help="the robot's name in the key expressions (roomhear up prints it)")
    rc.add_argument("--rirs", choices=["on", "off"], default="on", help="the RIR samples too (float32)")
    rc.add_argument("--until-end", action="store_true", help="stop when the mission ends (default: Ctrl-C)")
    rc.set_defaults(func=cmd_record)

    br = sub.add_parser("ros2-bridge", help="a running robot's topics on a ROS 2 network using rmw_zenoh")
    br.add_argument("--connect", required=True, help="Zenoh endpoint of the robot's services")
    br.add_argument("--ros-connect", required=True, help="the ROS 2 side's Zenoh router (rmw_zenohd)")
    br.add_argument("--robot", default="rh1", help="the robot's name in the key expressions (roomhear up prints it)")
    br.add_argument("--domain", type=int, default=0, help="ROS_DOMAIN_ID")
    br.add_argument("--distro", default="jazzy", help="jazzy (type hashes) or humble (none)")
    br.set_defaults(func=cmd_ros2_bridge)

    vw = sub.add_parser("view", help="a live view of a running robot in Foxglove (docs/ros2.md)")
    vw.add_argument("--connect", required=True, help="Zenoh endpoint of the robot's services")
    vw.add_argument("--robot", default="rh1", help="the robot's name in the key expressions (roomhear up prints it)")
    vw.add_argument("--port", type=int, default=8765, help="the Foxglove WebSocket server's port")
    vw.set_defaults(func=cmd_view)

    ur = sub.add_parser("urdf", help="the rig as a URDF (its joints are /joint_states')")
    ur.add_argument("--mic-height", type=float, default=0.5, help="the array's plane above the floor, m")
    ur.add_argument("--out", help="write it here (default: print it)")
    ur.set_defaults(func=cmd_urdf)


def build_parser() -> argparse.ArgumentParser:
    from roomhear_svc import __version__

    p = Parser(prog="roomhear", description="A robot that maps a room by ear.")
    p.add_argument("--version", action="version", version=f"roomhear {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    add_sim_commands(sub)
    add_ros2_commands(sub)

    u = sub.add_parser("up", help="start the sim world, the drivers and the planner as services")
    add_world_options(u)
    u.add_argument("--rig", help="rig file (default deploy/rigs/sim.toml)")
    u.add_argument("--listen", default="tcp/127.0.0.1:7447", help="Zenoh endpoint to listen on")
    u.add_argument("--db", help="map database (default: the rig file's planner.db, else the robot's state folder)")
    u.set_defaults(func=cmd_up)

    de = sub.add_parser("demo", help="the main job: services up, a mission through them, the map, a picture")
    add_world_options(de)
    de.add_argument("--planner", default="paper", help=PLANNER_HELP)
    de.add_argument("--rig", help="rig file (default deploy/rigs/sim.toml)")
    de.add_argument("--listen", help="Zenoh endpoint (default: a free loopback port)")
    de.add_argument("--out", default="out", help="directory for mission.json, map.json, map.png, map.sqlite")
    de.add_argument("--json", action="store_true", help="progress as the planner's JSON lines, not one line a stop")
    de.set_defaults(func=cmd_demo)

    ev = sub.add_parser("eval", help="Monte-Carlo evaluation of planners over a scenario")
    ev.add_argument(
        "--scenario",
        required=True,
        help=SCENARIO_HELP,
    )
    ev.add_argument("--trials", type=int, default=100, help="missions per planner, 1 to 1000000")
    ev.add_argument("--jobs", type=int, default=1, help="parallel worker processes")
    ev.add_argument("--seed", type=int, default=0, help="the first trial's seed; trial k takes seed + k")
    ev.add_argument("--planner", default="paper,fast", help="comma-separated planners")
    ev.add_argument("--out", required=True, help="directory for summary.json, trials.jsonl, errors.png, steps.png")
    ev.add_argument("--fidelity", choices=["rir", "sweep"], default="rir", help="simulate every sweep, or the RIRs")
    ev.add_argument(
        "--closure",
        choices=("evidence", "walls", "paper"),
        default="evidence",
        help=CLOSURE_HELP + "; each planner takes the rules it has, evidence otherwise",
    )
    ev.add_argument("--resume", action="store_true", help="keep the finished trials of an interrupted run")
    ev.add_argument("--fs", type=float, default=96_000.0, help="sample rate, Hz: 96000 (the paper's) or 48000")
    ev.add_argument("--scheduler", help="run the trials on a Dask cluster (dask.distributed scheduler address)")
    ev.set_defaults(func=cmd_eval)

    ro = sub.add_parser("router", help="run a Zenoh router for the robot's services")
    ro.add_argument("--listen", default="tcp/127.0.0.1:7447", help="Zenoh endpoint to listen on")
    ro.add_argument("--config", help="a zenoh JSON5 config (TLS, access control), e.g. deploy/zenoh/router.json5")
    ro.set_defaults(func=cmd_router)

    for name, what, func, timeout in (
        ("map", "print the current map (roomhear.map/2 JSON) from a running planner", cmd_map, 5.0),
        ("estop", "emergency stop: halt every axis until re-armed", cmd_estop, None),
        ("rearm", "re-arm after an emergency stop; a paused mission resumes", cmd_rearm, 30.0),
        ("cancel", "end the running mission: motors stopped, its map kept", cmd_cancel, 10.0),
    ):
        c = sub.add_parser(name, help=what)  # one-shot clients of running services
        c.add_argument("--connect", required=True, help="Zenoh endpoint of the robot's router")
        c.add_argument("--robot", default="rh1", help="the robot's name in the key expressions (roomhear up prints it)")
        if timeout is not None:
            c.add_argument("--timeout", type=float, default=timeout, help="seconds to wait for an answer")
        if name == "cancel":
            c.add_argument("--mission-id", help="the mission to end (default: the one running)")
        c.set_defaults(func=func)

    for name, what in (("driver", "run one driver service (base, arms or audio)"), ("world", "run the sim world")):
        sp = sub.add_parser(name, help=what, add_help=False)
        sp.set_defaults(func=None, service=True)
    pl = sub.add_parser("planner", help="run the planner service", add_help=False)
    pl.set_defaults(func=None, service=True)

    sub.add_parser("devices", help="the sound devices, channels and rates").set_defaults(func=cmd_devices)
    lo = sub.add_parser("locate", help="walls seen from one stop, from your own recorded RIRs")
    lo.add_argument("--rirs", required=True, help="npz with rirs, mics, fs and optionally c, t0 (docs/locate.md)")
    lo.add_argument("--out", help="write the result (schema roomhear.locate/2, docs/locate.md); default: print it")
    lo.set_defaults(func=cmd_locate)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Every command ends here: its exit code, or one line on stderr saying what failed (errors.py)."""
    import os

    from pydantic import ValidationError

    from roomhear_svc.errors import one_line
    from roomhear_svc.runtime import keep_freed_buffers

    keep_freed_buffers()
    parser = build_parser()
    args, rest = parser.parse_known_args(_negative_values(list(sys.argv[1:] if argv is None else argv)))
    prog = f"roomhear {args.command}" if getattr(args, "command", None) else "roomhear"
    try:
        if getattr(args, "service", False):
            if args.command == "planner":
                from roomhear_svc.planner_service import main as planner_main

                return planner_main(rest)
            return cmd_service(args, rest)
        if rest:
            parser.error(f"unrecognized arguments: {' '.join(rest)}")
        if not getattr(args, "func", None):
            parser.print_help()
            return 0
        return int(args.func(args))
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except ValidationError as exc:
        print(f"{prog}: error: {option_error(exc)}", file=sys.stderr)
        return 2
    except Exception as exc:  # the user sees one line; ROOMHEAR_DEBUG keeps the traceback
        if os.environ.get("ROOMHEAR_DEBUG"):
            raise
        print(f"{prog}: error: {one_line(exc, args)}", file=sys.stderr)
        return 2


# Model fields that a command-line option of another name sets (the rest: --field-name).
OPTION_OF = {
    "snr_db": "--snr",
    "odometry_error_frac": "--odometry-error",
    "heading_drift_deg_per_m": "--heading-drift",
    "odometry_heading_error_rad_per_m": "--heading-drift",
    "mic_position_error_m": "--mic-error",
    "c_true_m_s": "--c-true",
    "mic_height_m": "--mic-height",
    "fs_hz": "--fs",
    "extensions_m": "--extension",
}


def option_error(exc: Any) -> str:
    """A pydantic error as the option that set the field would say it: ``--snr: must be >= -20, got -100``."""
    e = exc.errors()[0]
    loc = [str(p) for p in e.get("loc", ()) if not isinstance(p, int)]
    field = loc[-1] if loc else ""
    option = OPTION_OF.get(field, "--" + field.replace("_", "-") if field else "")
    msg = str(e.get("msg", exc)).removeprefix("Value error, ")
    got = e.get("input")
    shown = f", got {got!r}" if got is not None and not isinstance(got, dict) else ""
    text = f"{msg[0].lower() + msg[1:] if msg else msg}{shown}"
    return f"{option}: {text}" if option else text  # a model's own check names its field in its message


if __name__ == "__main__":
    sys.exit(main())
