"""``roomhear eval``: Monte-Carlo trials of the paper's experiment, for any planners, in parallel.

Every trial draws its room and its seed from (seed, scenario, index) alone, so
the numbers depend neither on ``--jobs`` nor on the executor (local processes
or a Dask cluster); each row records the ``roomhear mission`` command that
reruns it alone. Finished trials are appended to ``DIR/trials.jsonl`` as they
end, which is what ``--resume`` keeps.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable, Iterable
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from roomhear_svc.geometry import polygon_area

SCHEMA = "roomhear.eval/1"
WRONG_CM = 5.0  # a success this far off (a corner, the height) is a confident wrong map
SCENARIOS = (
    "fixed",
    "random",
    "polygon",
    "noisy",
    "fixed3d",
    "random3d",
    "polygon3d",
    "noisy3d",
    "lshape",
    "lshape3d",
    "floorplan",  # appended: a scenario's index seeds its trials, so the others' trials stay as they were
    "floorplan3d",
    "real3d",  # random3d through transducers drawn per trial, in noise
    "furnished3d",  # real3d with 1-4 pieces of furniture
)
# Drawn per surface in the 3D scenarios (pyroomacoustics names; their mean absorption is used), redrawn
# until Sabine's RT60 lies in RT60_3D_S: rooms from bare to furnished.
MATERIALS_3D = {
    "walls": ("plasterboard", "brickwork", "wood_16mm", "wooden_lining", "glass_window", "curtains_cotton_0.5"),
    "floor": (
        "concrete_floor",
        "linoleum_on_concrete",
        "stage_floor",
        "carpet_thin",
        "carpet_soft_10mm",
        "carpet_cotton",
    ),
    "ceiling": ("plasterboard", "hard_surface", "wood_16mm", "felt_5mm"),
}
RT60_3D_S = (0.3, 1.2)
MIC_HEIGHT_3D_M = (0.3, 1.2)
FS = 96_000


# MissionConfig.closure per planner; others take evidence (the default)
CLOSURES = {"paper": ("evidence", "walls", "paper"), "fast": ("evidence", "walls")}


def trial_seed(seed: int, scenario: str, index: int) -> int:
    ss = np.random.SeedSequence([seed & 0xFFFFFFFF, SCENARIOS.index(scenario), index])
    return int(ss.generate_state(1)[0] & 0x7FFFFFFF)


def random_convex(rng: np.random.Generator, n: int, area: float) -> list[list[float]]:
    """A convex n-gon inscribed in a circle (so always convex), no sliver corners, of the given area."""
    while True:
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        gaps = np.diff(np.r_[ang, ang[0] + 2 * np.pi])
        if gaps.min() > 0.45 and gaps.max() < np.pi - 0.3:
            break
    pts = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    a = abs(polygon_area(pts))
    pts *= math.sqrt(area / a)
    pts -= pts.min(axis=0)
    return np.round(pts, 6).tolist()


def random_l(rng: np.random.Generator) -> list[list[float]]:
    """An L room (counter-clockwise): two arms 2-6 m long and 1.5-4 m wide sharing a corner square, each
    reaching at least 0.5 m beyond the other's width."""
    while True:
        la, lb = rng.uniform(2.0, 6.0, 2)
        wa, wb = rng.uniform(1.5, 4.0, 2)
        if la > wb + 0.5 and lb > wa + 0.5:
            break
    la, lb, wa, wb = (float(round(v, 4)) for v in (la, lb, wa, wb))
    return [[0.0, 0.0], [la, 0.0], [la, wa], [wb, wa], [wb, lb], [0.0, lb]]


FLOORPLAN_WALLS = (6, 8, 10)
FLOORPLAN_AREA_M2 = (15.0, 80.0)
FLOORPLAN_CELL_M = (1.5, 4.0)  # the grid's columns and rows: every wall and every passage at least 1.5 m


def random_floorplan(rng: np.random.Generator) -> list[list[float]]:
    """A random orthogonal simple polygon (counter-clockwise) with 6, 8 or 10 walls, at least one reflex
    corner, of 15-80 m^2: cells of a 3 x 3 grid of random widths, connected, without holes, no two
    touching at a corner only (the boundary is then one simple polygon)."""
    while True:
        xs = np.r_[0.0, np.cumsum(np.round(rng.uniform(*FLOORPLAN_CELL_M, 3), 4))]
        ys = np.r_[0.0, np.cumsum(np.round(rng.uniform(*FLOORPLAN_CELL_M, 3), 4))]
        cells = rng.random((3, 3)) < rng.uniform(0.5, 0.9)
        if not cells.any() or not _simple_cells(cells):
            continue
        corners = _cell_boundary(cells, xs, ys)
        area = abs(polygon_area(np.array(corners)))
        if len(corners) in FLOORPLAN_WALLS and FLOORPLAN_AREA_M2[0] <= area <= FLOORPLAN_AREA_M2[1]:
            return corners


def _simple_cells(cells: np.ndarray) -> bool:
    """Connected, without holes, and no 2 x 2 block holding a diagonal pair alone."""
    from scipy import ndimage

    pad = np.pad(cells, 1)
    if any(ndimage.label(grid)[1] != 1 for grid in (pad, ~pad)):  # the cells; the outside, with any hole
        return False
    blocks = np.stack([pad[:-1, :-1], pad[1:, 1:], pad[:-1, 1:], pad[1:, :-1]])
    diagonal = (blocks[0] == blocks[1]) & (blocks[2] == blocks[3]) & (blocks[0] != blocks[2])
    return not diagonal.any()


def _cell_boundary(cells: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> list[list[float]]:
    """The cells' outline, counter-clockwise (the room on the left of each edge), collinear runs merged."""
    nxt: dict[tuple[int, int], tuple[int, int]] = {}
    pad = np.pad(cells, 1)
    for i, j in np.argwhere(cells):  # cell (i, j) spans xs[i]..xs[i+1], ys[j]..ys[j+1]
        if not pad[i + 1, j]:
            nxt[(i, j)] = (i + 1, j)  # bottom, left to right
        if not pad[i + 2, j + 1]:
            nxt[(i + 1, j)] = (i + 1, j + 1)  # right, upwards
        if not pad[i + 1, j + 2]:
            nxt[(i + 1, j + 1)] = (i, j + 1)  # top, right to left
        if not pad[i, j + 1]:
            nxt[(i, j + 1)] = (i, j)  # left, downwards
    start = min(nxt)
    loop, v = [start], nxt[start]
    while v != start:
        loop.append(v)
        v = nxt[v]

    def turns(k: int) -> bool:
        (ai, aj), (bi, bj), (ci, cj) = loop[k - 1], loop[k], loop[(k + 1) % len(loop)]
        return (bi - ai) * (cj - bj) != (bj - aj) * (ci - bi)

    return [[round(float(xs[i]), 4), round(float(ys[j]), 4)] for k, (i, j) in enumerate(loop) if turns(k)]


def materials_3d(rng: np.random.Generator, corners: list[list[float]], height: float) -> dict[str, str]:
    """Surfaces drawn from ``MATERIALS_3D`` until the room's Sabine RT60 lies in ``RT60_3D_S`` (after
    1000 draws, the one nearest to it)."""
    from roomhear_svc import registry  # the simulator's room, by entry point (roomhear_svc never imports sim)

    best: tuple[float, dict[str, str]] | None = None
    for _ in range(1000):
        m = {k: str(v[int(rng.integers(len(v)))]) for k, v in MATERIALS_3D.items()}
        world = registry.create("world", "sim", {"room": {"corners": corners, "height": height, "materials": m}})
        rt = world.room.sabine_rt60()
        miss = max(RT60_3D_S[0] - rt, rt - RT60_3D_S[1], 0.0)
        if miss == 0.0:
            return m
        if best is None or miss < best[0]:
            best = (miss, m)
    assert best is not None
    return best[1]


REAL_SNR_DB = 40.0


def _u(rng: np.random.Generator, lo: float, hi: float, digits: int = 4) -> float:
    return float(round(rng.uniform(lo, hi), digits))


def random_transducers(rng: np.random.Generator) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """A loudspeaker and four capsules of one type (``sim.transducers`` models), as rigs differ.

    The loudspeaker: a band-pass of 60-250 Hz to 8-16 kHz (order 2-6), a cone resonance of -6 to
    +9 dB at 0.8-4 kHz, a baffle edge 0.1-1 ms away diffracting 0-50 % back. The capsules: 20-80 Hz
    to 12-20 kHz, a 2-8 dB resonance at 8-14 kHz, each unit within 1 dB and 3 % of its type.
    """
    spk = {
        "band_hz": [_u(rng, 60, 250, 1), _u(rng, 8_000, 16_000, 0)],
        "order": int(rng.integers(2, 7)),
        "resonance_hz": _u(rng, 800, 4_000, 0),
        "resonance_q": _u(rng, 1.5, 5.0, 2),
        "resonance_db": _u(rng, -6.0, 9.0, 2),
        "baffle_delay_s": _u(rng, 1e-4, 1e-3, 6),
        "baffle_gain": _u(rng, 0.0, 0.5, 3),
    }
    band = [_u(rng, 20, 80, 1), _u(rng, 12_000, 20_000, 0)]
    f0, db = _u(rng, 8_000, 14_000, 0), _u(rng, 2.0, 8.0, 2)
    mics = [
        {
            "band_hz": band,
            "order": 2,
            "resonance_hz": float(round(f0 * rng.uniform(0.97, 1.03))),
            "resonance_db": float(round(db + rng.uniform(-1.0, 1.0), 2)),
        }
        for _ in range(4)
    ]
    return {"model": spk}, [{"model": m} for m in mics]


# kind: (box or plate, depth m, width m, height m or the plate's z); boxes stand against a wall
FURNITURE = {
    "bookshelf": ("box", (0.3, 0.45), (0.8, 2.0), (1.8, 2.2)),
    "wardrobe": ("box", (0.55, 0.65), (1.0, 2.0), (1.9, 2.3)),
    "sofa": ("box", (0.8, 1.0), (1.6, 2.4), (0.75, 0.9)),
    "table": ("plate", (0.6, 1.0), (0.8, 1.6), (0.72, 0.76)),
}
FURNITURE_GAP_M = 0.1  # between two pieces' footprints, and a table's from the walls


def random_furniture(rng: np.random.Generator, w: float, d: float, height: float) -> list[dict[str, Any]]:
    """1-4 pieces for a ``w`` x ``d`` rectangle (``FURNITURE``): shelves, wardrobes and sofas against a
    wall (0-3 cm off it), tables anywhere clear of the walls; footprints apart, each piece drawn again
    (20 tries) where it does not fit, and left out after that."""
    pieces: list[dict[str, Any]] = []
    boxes: list[tuple[float, float, float, float]] = []  # footprints: x0, y0, x1, y1
    kinds = list(FURNITURE)
    for _ in range(int(rng.integers(1, 5))):
        name = kinds[int(rng.integers(len(kinds)))]
        kind, depth, width, tall = FURNITURE[name]
        for _ in range(20):
            dp, wd, ht = (_u(rng, *r, 3) for r in (depth, width, tall))
            if kind == "box":
                ht = min(ht, round(height - 0.1, 3))
                side = int(rng.integers(4))  # south, east, north, west
                along = w if side in (0, 2) else d
                if wd > along - 0.2:
                    continue
                t, gap = _u(rng, 0.1 + wd / 2, along - 0.1 - wd / 2, 3), _u(rng, 0.0, 0.03, 3)
                cx, cy, sx, sy = {
                    0: (t, gap + dp / 2, wd, dp),
                    1: (w - gap - dp / 2, t, dp, wd),
                    2: (t, d - gap - dp / 2, wd, dp),
                    3: (gap + dp / 2, t, dp, wd),
                }[side]
            else:
                sx, sy = wd, dp
                lo_x, lo_y = 0.6 + sx / 2, 0.6 + sy / 2
                if lo_x >= w - lo_x or lo_y >= d - lo_y:
                    continue
                cx, cy = _u(rng, lo_x, w - lo_x, 3), _u(rng, lo_y, d - lo_y, 3)
            box = (cx - sx / 2, cy - sy / 2, cx + sx / 2, cy + sy / 2)
            g = FURNITURE_GAP_M
            if any(box[0] < b[2] + g and b[0] < box[2] + g and box[1] < b[3] + g and b[1] < box[3] + g for b in boxes):
                continue
            boxes.append(box)
            size = [round(sx, 3), round(sy, 3)] + ([ht] if kind == "box" else [])
            piece: dict[str, Any] = {"kind": kind, "center": [round(cx, 4), round(cy, 4)], "size": size}
            piece["material"] = "wood_16mm"
            if kind == "plate":
                piece["z_m"] = ht
            pieces.append(piece)
            break
    return pieces


def scenario_trial(scenario: str, seed: int, fs: float = FS) -> dict[str, Any]:
    """The world and audio options of one trial (everything ``roomhear mission`` needs to rerun it)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x726F6F6D]))
    world: dict[str, Any] = {"seed": seed, "engine": "fast"}
    if fs != FS:
        world["fs_hz"] = float(fs)
    audio: dict[str, Any] = {"fidelity": "rir", "snr_db": None}
    base = scenario.removesuffix("3d")
    if scenario not in SCENARIOS:
        raise ValueError(f"--scenario: one of {', '.join(SCENARIOS)}, got {scenario!r}")
    corners: list[list[float]]
    if base == "fixed":
        corners = [[0, 0], [6, 0], [6, 5], [0, 5]]
    elif base == "lshape":
        corners = random_l(rng)
    elif base == "floorplan":
        corners = random_floorplan(rng)
    elif base in ("random", "noisy", "real", "furnished"):
        w, h = (float(round(v, 4)) for v in rng.uniform(3.0, 10.0, 2))
        corners = [[0, 0], [w, 0], [w, h], [0, h]]
    else:
        corners = random_convex(rng, 5 + seed % 2, float(rng.uniform(15.0, 60.0)))
    world["room"] = {"corners": corners}
    if scenario.endswith("3d"):
        height = 3.0 if base == "fixed" else float(round(rng.uniform(2.4, 4.0), 4))
        world["room"]["height"] = height
        if base != "fixed":  # the fixed room keeps the paper's uniform RT60 of 0.8 s
            world["room"]["materials"] = materials_3d(rng, corners, height)
        world["mic_height_m"] = float(round(rng.uniform(*MIC_HEIGHT_3D_M), 4))
    if base in ("real", "furnished"):
        world["loudspeaker"], world["microphones"] = random_transducers(rng)
        audio["snr_db"] = REAL_SNR_DB
    if base == "furnished":
        w, d = corners[2]
        world["room"]["furniture"] = random_furniture(rng, float(w), float(d), float(world["room"]["height"]))
    if base == "noisy":
        audio["snr_db"] = 30.0
        world.update(
            odometry_error_frac=0.01,
            odometry_heading_error_rad_per_m=math.radians(0.5),
            mic_position_error_m=0.001,
            c_true_m_s=float(round(343.0 * (1 + rng.uniform(-0.01, 0.01)), 4)),
        )
    return {"world": world, "audio": audio}


def command_for(spec: dict[str, Any], planner: str, room_file: str, closure: str = "evidence") -> str:
    w, a = spec["world"], spec["audio"]
    parts = [
        "roomhear mission",
        f"--room-file {room_file}",
        f"--seed {w['seed']}",
        f"--planner {planner}",
        f"--fidelity {a['fidelity']}",
    ]
    if closure != "evidence" and closure in CLOSURES.get(planner, ()):
        parts.append(f"--closure {closure}")
    if "mic_height_m" in w:
        parts.append(f"--mic-height {w['mic_height_m']}")
    if "fs_hz" in w:
        parts.append(f"--fs {w['fs_hz']:g}")
    if a.get("snr_db") is not None:
        parts.append(f"--snr {a['snr_db']}")
    for opt in ("loudspeaker", "microphones"):
        if opt in w:
            parts.append(f"--{opt} '{json.dumps(w[opt], separators=(',', ':'))}'")
    for opt, key in (
        ("--odometry-error", "odometry_error_frac"),
        ("--mic-error", "mic_position_error_m"),
        ("--c-true", "c_true_m_s"),
    ):
        if key in w:
            parts.append(f"{opt} {w[key]}")
    if "odometry_heading_error_rad_per_m" in w:
        parts.append(f"--heading-drift {math.degrees(w['odometry_heading_error_rad_per_m']):.6g}")
    return " ".join(parts)


def run_trial(
    scenario: str, planner: str, index: int, seed: int, fidelity: str, fs: float = FS, closure: str = "evidence"
) -> dict[str, Any]:
    """One trial, in whatever process runs it; an exception is a failed trial with its reason, not a lost run.
    ``closure`` (``MissionConfig.closure``) applies where the planner has it (``CLOSURES``), else the evidence."""
    try:
        return _run_trial(scenario, planner, index, seed, fidelity, fs, closure)
    except Exception as exc:  # noqa: BLE001  (recorded, and visible in the summary)
        spec = scenario_trial(scenario, seed, fs)
        return {
            "scenario": scenario,
            "planner": planner,
            "index": index,
            "seed": seed,
            "success": False,
            "reason": f"error: {type(exc).__name__}: {exc}",
            "stops": 0,
            "verification_stops": 0,
            "measurements": 0,
            "rig_time_s": 0.0,
            "compute_time_s": 0.0,
            "side_error_cm": [],
            "corner_error_cm": [],
            "room": spec["world"]["room"]["corners"],
            "spec": spec,
        }


def _run_trial(
    scenario: str, planner: str, index: int, seed: int, fidelity: str, fs: float, closure: str
) -> dict[str, Any]:
    from roomhear_svc.config import MissionConfig, world_spec
    from roomhear_svc.inprocess import sim_rig
    from roomhear_svc.mission import run_mission

    spec = scenario_trial(scenario, seed, fs)
    spec["audio"]["fidelity"] = fidelity
    rig = sim_rig(spec["world"], spec["audio"])
    t = time.process_time()
    how = closure if closure in CLOSURES.get(planner, ()) else "evidence"
    cfg = MissionConfig(seed=seed, planner=planner, closure=how, **world_spec(spec["world"]))
    res = run_mission(rig.base, rig.arms, rig.audio, cfg, truth=rig.world.truth())
    err = res.get("errors", {})
    three_d = cfg.space == "3d"
    # in a 3D room a success maps the height too
    ok = bool(res["success"] and err.get("shape_correct") and (not three_d or res["height_m"] is not None))
    off_cm = max(100 * (err.get("max_corner_error_m") or 0.0), err.get("height_cm") or 0.0)
    return {
        "scenario": scenario,
        "planner": planner,
        "index": index,
        "seed": seed,
        "success": ok,
        "claimed": bool(res["success"]),
        "reflectors": len(res.get("reflectors", [])),
        "furniture_walls": furniture_walls(res, rig.world),
        "wrong_success": bool(res["success"]) and (not err.get("shape_correct") or off_cm > WRONG_CM),
        "reason": res["reason"],
        "stops": res["stops"],
        "verification_stops": res["verification_stops"],
        "measurements": res["measurements"],
        "rig_time_s": res["rig_time_s"],
        "compute_time_s": time.process_time() - t,
        "side_error_cm": [e * 100 for e in err.get("side_error_m", [])] if ok else [],
        "corner_error_cm": [e * 100 for e in err.get("corner_error_m", [])] if ok else [],
        "height_error_cm": err.get("height_cm") if ok else None,
        "room": spec["world"]["room"]["corners"],
        "spec": spec,
    }


def scenario_has_furniture(rows: list[dict[str, Any]]) -> bool:
    return any(x.get("spec", {}).get("world", {}).get("room", {}).get("furniture") for x in rows)


def furniture_walls(res: dict[str, Any], world: Any) -> int:
    """The map's walls that lie on a piece of furniture's vertical face (within 3 degrees and 5 cm) and on no
    wall of the room: furniture reported as a wall. ``world``: the simulator's (its room's ``furniture``)."""
    pieces = getattr(world.room, "furniture", ())
    if not pieces:
        return 0
    x, y, heading = world.start_pose
    c, s = math.cos(heading), math.sin(heading)
    normals = world.room.wall_normals()  # inward
    true = [(-n, float(-n @ world.room.walls[i, 0])) for i, n in enumerate(normals)]  # outward normal, offset
    faces = [(f.normal[:2], float(f.normal[:2] @ f.centre[:2])) for i, p in enumerate(pieces) for f in p.faces(i)
             if abs(f.normal[2]) < 0.5]  # fmt: skip
    count = 0
    for w in res["walls"]:
        n0 = np.asarray(w["normal"], dtype=float)
        n = np.array([c * n0[0] - s * n0[1], s * n0[0] + c * n0[1]])  # into the room frame
        off = float(w["offset_m"]) + float(n @ np.array([x, y]))

        def on(plane: tuple[np.ndarray, float], n: np.ndarray = n, off: float = off) -> bool:
            m, o = plane
            same = float(n @ m) > math.cos(math.radians(3)) and abs(off - o) < 0.05
            flipped = float(n @ m) < -math.cos(math.radians(3)) and abs(off + o) < 0.05
            return same or flipped

        if any(on(f) for f in faces) and not any(on(t) for t in true):
            count += 1
    return count


def _stats(x: list[float]) -> dict[str, float | None]:
    if not x:
        return {"median": None, "mean": None, "p95": None, "max": None}
    a = np.asarray(x, dtype=float)
    return {
        "median": float(np.median(a)),
        "mean": float(a.mean()),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
    }


def wrong_success(row: dict[str, Any]) -> bool:
    """A mission that said success with a wrong shape, or a corner or the height over ``WRONG_CM`` off.

    Rows written before trials kept ``claimed`` say it in their reason (a success is "room closed: ...").
    """
    if "wrong_success" in row:
        return bool(row["wrong_success"])
    if not row["reason"].startswith("room closed"):
        return False
    off = max([*row["corner_error_cm"], row.get("height_error_cm") or 0.0])
    return not row["success"] or off > WRONG_CM


def summarise(rows: list[dict[str, Any]], planners: list[str]) -> dict[str, Any]:
    out = {}
    for p in planners:
        r = sorted((x for x in rows if x["planner"] == p), key=lambda x: x["index"])
        ok = [x for x in r if x["success"]]
        out[p] = {
            "trials": len(r),
            "success_rate": len(ok) / len(r) if r else None,
            "wrong_successes": sum(wrong_success(x) for x in r),
            **(
                {"furniture_walls": sum(x["furniture_walls"] for x in r if "furniture_walls" in x)}
                if scenario_has_furniture(r)
                else {}
            ),
            "dimension_error_cm": _stats([e for x in ok for e in x["side_error_cm"]]),
            "corner_error_cm": _stats([e for x in ok for e in x["corner_error_cm"]]),
            "height_error_cm": _stats([x["height_error_cm"] for x in ok if x.get("height_error_cm") is not None]),
            "stops": _stats([x["stops"] for x in r]),
            # of them, those the closure's evidence asked after the walls closed (rows of older runs lack it)
            "verification_stops": _stats([x["verification_stops"] for x in r if "verification_stops" in x]),
            "sweeps": _stats([x["measurements"] for x in r]),
            "rig_time_s": _stats([x["rig_time_s"] for x in r]),
            "compute_time_s": _stats([x["compute_time_s"] for x in r]),
        }
    return out


class Progress:
    """A bar with an ETA on a terminal, a plain line per trial in a log."""

    def __init__(self, total: int, done: int = 0) -> None:
        self.total, self.done, self.t0, self.start_done = total, done, time.monotonic(), done
        self.tty = sys.stderr.isatty()

    def step(self, row: dict[str, Any]) -> None:
        self.done += 1
        rate = (self.done - self.start_done) / max(time.monotonic() - self.t0, 1e-9)
        eta = (self.total - self.done) / rate if rate > 0 else math.inf
        if self.tty:
            width = 30
            fill = int(width * self.done / self.total)
            sys.stderr.write(f"\r[{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} ETA {eta:6.0f} s")
            if self.done == self.total:
                sys.stderr.write("\n")
            sys.stderr.flush()
        else:
            print(
                f"trial {self.done}/{self.total}: {row['planner']} #{row['index']} seed {row['seed']} "
                f"{'ok' if row['success'] else 'FAILED'} stops {row['stops']} ETA {eta:.0f} s",
                flush=True,
            )


def evaluate(
    scenario: str,
    trials: int,
    planners: list[str],
    seed: int,
    out_dir: str | Path,
    jobs: int = 1,
    fidelity: str = "rir",
    resume: bool = False,
    executor: Executor | None = None,
    log: Callable[[str], None] = print,
    fs: float = FS,
    closure: str = "evidence",
) -> dict[str, Any]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "rooms").mkdir(exist_ok=True)
    jsonl = out / "trials.jsonl"
    rows: list[dict[str, Any]] = []
    if resume and jsonl.exists():
        for line in jsonl.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                break  # a line cut short by the interruption: that trial runs again
        rows = [r for r in rows if r["scenario"] == scenario and r["planner"] in planners and r["index"] < trials]
    # rewrite what is kept, so that a line torn by the interruption does not stay in the file
    jsonl.write_text("".join(json.dumps(r) + "\n" for r in rows))
    done = {(r["planner"], r["index"]) for r in rows}
    todo = [(p, i) for p in planners for i in range(trials) if (p, i) not in done]
    prog = Progress(len(planners) * trials, len(done))
    own = executor is None
    ex = executor or ProcessPoolExecutor(max_workers=jobs)
    try:
        futs = [
            ex.submit(run_trial, scenario, p, i, trial_seed(seed, scenario, i), fidelity, fs, closure) for p, i in todo
        ]
        with jsonl.open("a") as f:
            for fut in _completed(futs):
                row = fut.result()
                f.write(json.dumps(row) + "\n")
                f.flush()
                rows.append(row)
                prog.step(row)
    finally:
        if own:
            ex.shutdown(cancel_futures=True)
    rows.sort(key=lambda r: (planners.index(r["planner"]), r["index"]))
    for r in rows:
        room_file = out / "rooms" / f"{scenario}-{r['index']}.json"
        room_file.write_text(json.dumps(r["spec"]["world"]["room"] if "spec" in r else {"corners": r["room"]}))
        r["command"] = command_for(r["spec"], r["planner"], str(room_file), closure)
    summary = {
        "schema": SCHEMA,
        "scenario": scenario,
        "trials": trials,
        "seed": seed,
        "fidelity": fidelity,
        "fs_hz": fs,
        "closure": closure,
        "planners": summarise(rows, planners),
        "rows": [{k: v for k, v in r.items() if k != "spec"} for r in rows],
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    histograms(rows, planners, out, scenario)
    return summary


def _completed(futs: Iterable[Any]) -> Iterable[Any]:
    return as_completed(list(futs))


def histograms(rows: list[dict[str, Any]], planners: list[str], out: Path, scenario: str) -> None:
    from roomhear_svc.plots import plt

    for name, key, xlabel in (
        ("errors.png", "corner_error_cm" if scenario.startswith("polygon") else "side_error_cm", "absolute error (cm)"),
        ("steps.png", "stops", "robot steps (stops) to finish"),
    ):
        fig, ax = plt.subplots(figsize=(7, 4))
        for p in planners:
            vals = [
                v
                for r in rows
                if r["planner"] == p and (key == "stops" or r["success"])
                for v in (r[key] if isinstance(r[key], list) else [r[key]])
            ]
            if vals:
                ax.hist(vals, bins=40, alpha=0.6, label=f"{p} ({len(vals)})")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("count")
        ax.set_title(f"{scenario}: {xlabel}")
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
