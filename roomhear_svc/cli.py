"""The ``roomhear`` command line."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


class CliError(ValueError):
    pass


def _parse_room(args: argparse.Namespace) -> dict[str, Any]:
    if args.room and args.room_file:
        raise CliError("--room and --room-file: give one, not both")
    if args.room_file:
        try:
            data = json.loads(Path(args.room_file).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise CliError(f"--room-file: cannot read {args.room_file}: {exc}") from exc
        return data
    spec = args.room or "6x5"
    try:
        w, h = (float(v) for v in spec.lower().split("x"))
    except ValueError as exc:
        raise CliError(f"--room: expected WIDTHxDEPTH in metres such as 6x5, got {spec!r}") from exc
    if not (0.5 < w <= 100 and 0.5 < h <= 100):
        raise CliError(f"--room: sides must be in (0.5, 100] m, got {spec!r}")
    data = {"corners": [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]]}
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


def add_world_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("simulated world")
    g.add_argument("--room", help="rectangle WIDTHxDEPTH in metres (default 6x5)")
    g.add_argument("--room-file", help='JSON {"corners": [[x, y], ...], "rt60"?, "height"?}')
    g.add_argument("--rt60", type=float, default=None, help="reverberation time, s (default 0.8)")
    g.add_argument("--start", help="start X,Y in the room frame, m (default: random)")
    g.add_argument("--heading", type=float, default=None, help="start heading, degrees (default: random)")
    g.add_argument("--seed", type=int, default=0, help="seed of every random choice (default 0)")
    g.add_argument("--snr", type=float, default=None, help="direct-path peak to noise RMS, dB (default: no noise)")
    g.add_argument("--fidelity", choices=["rir", "sweep"], default="sweep", help="simulate the sweep or hand RIRs on")
    g.add_argument("--engine", choices=["fast", "pra"], default="fast", help="acoustic renderer")


def world_options(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, Any]]:
    world: dict[str, Any] = {"room": _parse_room(args), "seed": args.seed, "engine": args.engine}
    if args.start is not None:
        world["start"] = _parse_xy(args.start, "--start")
    if args.heading is not None:
        world["heading_deg"] = args.heading
    audio: dict[str, Any] = {"fidelity": args.fidelity, "snr_db": args.snr}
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
        f"heading {math.degrees(pose[2]):.1f} deg; fs {fs:.0f} Hz; fidelity {args.fidelity}"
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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="roomhear", description="A robot that maps a room by ear.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    m = sub.add_parser("measure", help="one simulated stop: sweep, RIRs, picked TOAs against the truth")
    add_world_options(m)
    m.add_argument("--rotation", type=float, default=0.0, help="arm turret rotation, degrees")
    m.add_argument("--extension", type=float, default=0.3, help="microphone extension, m (0.1 to 0.5)")
    m.add_argument("--rir-length", type=float, default=0.06, help="RIR length kept, s")
    m.add_argument("--peaks", type=int, default=20, help="peaks picked per RIR")
    m.add_argument("--plot", help="write a picture of the four RIRs (PNG)")
    m.set_defaults(func=cmd_measure)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    from pydantic import ValidationError

    try:
        return int(args.func(args))
    except (CliError, ValidationError, ValueError) as exc:
        print(f"roomhear: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
