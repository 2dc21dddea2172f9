"""`roomhear locate` on measured RIRs: the dEchorate subset in ../shared/reference/dechorate.

Prints, per surface of the known 5.705 x 5.965 x 2.355 m room, the error of the plane
`locate` finds (its foot's distance from the true plane, and its tilt), beside the
baseline the dataset's hand annotations give (each image trilaterated from the
annotated first-order times, the plane its bisector with the calibrated source).
Our estimate never sees the annotations, nor the calibrated source: only the
nominal one (about 10 cm off), the RIRs and the calibrated microphones.

Run: python bench/real_rirs.py [--dir PATH] [--record]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from record import record  # bench/record.py, beside this script
from scipy import optimize

from roomhear_svc.locate import locate

HERE = Path(__file__).resolve()
DEFAULT = HERE.parents[2] / "shared" / "reference" / "dechorate"
SURFACES = ("west", "east", "south", "north", "floor", "ceiling")


def truth(room: np.ndarray) -> dict[str, tuple[np.ndarray, float]]:
    """Outward normal and offset along it of each surface."""
    n = {"west": [-1, 0, 0], "east": [1, 0, 0], "south": [0, -1, 0], "north": [0, 1, 0], "floor": [0, 0, -1]}
    n["ceiling"] = [0, 0, 1]
    off = {"west": 0.0, "east": room[0], "south": 0.0, "north": room[1], "floor": 0.0, "ceiling": room[2]}
    return {k: (np.array(v, dtype=float), float(off[k])) for k, v in n.items()}


def nearest(normal: np.ndarray, tr: dict[str, tuple[np.ndarray, float]]) -> str:
    """The true surface whose normal ``normal`` is nearest."""
    return max(tr, key=lambda s: float(normal @ tr[s][0]))


def plane_error(normal: np.ndarray, point: np.ndarray, true: tuple[np.ndarray, float]) -> tuple[float, float]:
    tn, off = true
    return abs(float(tn @ point) - off), float(np.degrees(np.arccos(np.clip(normal @ tn, -1, 1))))


def baseline(z: np.lib.npyio.NpzFile, a: np.lib.npyio.NpzFile, surf: int) -> tuple[np.ndarray, np.ndarray]:
    """The plane the annotated times of one surface give: (normal, foot)."""
    mics, src, c = z["mics"], z["source"], float(z["c"])
    r = c * a["first_order_s"][surf]
    guess = src + 2 * (truth(z["room"])[SURFACES[surf]][0]) * 1.0
    img = optimize.least_squares(lambda p: np.linalg.norm(mics - p, axis=1) - r, guess).x
    n = (img - src) / np.linalg.norm(img - src)
    return n, (img + src) / 2


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", default=str(DEFAULT))
    ap.add_argument("--record", action="store_true", help="write the figures to docs/benchmarks.md")
    args = ap.parse_args()
    d = Path(args.dir)
    z, a = np.load(d / "dechorate_rooge.npz"), np.load(d / "dechorate_rooge_annotations.npz")
    t = time.perf_counter()
    out = locate(z["rirs"].astype(float), z["mics"], float(z["fs"]), float(z["c"]), source=z["source_nominal"])
    took = time.perf_counter() - t
    tr = truth(z["room"])
    src_err = np.linalg.norm(np.array(out["source_fit"]["position"]) - z["source"])
    lines = [
        f"dEchorate subset: 12 measured RIRs at 48 kHz, room {' x '.join(f'{v:.3f}' for v in z['room'])} m; "
        f"locate took {took:.1f} s",
        f"source: {src_err * 100:.2f} cm from the calibrated one (given: the nominal, "
        f"{np.linalg.norm(z['source_nominal'] - z['source']) * 100:.1f} cm off; target <= 1.5 cm)",
        "  surface   ours: resolved planes nearest it   unresolved, most channels   annotations",
        "            (foot off cm / tilt deg)           (cm / deg, channels)        (cm / deg)",
    ]
    wrong = 0
    for k, name in enumerate(SURFACES):
        mine, candidates = [], []
        for p in out["planes"]:
            n = np.array(p["normal"])
            if max(tr, key=lambda s: float(n @ tr[s][0])) != name:
                continue
            e, ang = plane_error(n, np.array(p["point"]), tr[name])
            if p["resolved"]:
                mine.append(f"{e * 100:.1f}/{ang:.1f}")
                wrong += e > 0.05
            else:
                candidates.append((p["support"], -p["spread_m"], e, ang))
        best = max(candidates, default=None)
        cand = f"{best[2] * 100:.1f} / {best[3]:.1f}, {best[0]}" if best else "none"
        bn, bp = baseline(z, a, k)
        be, bang = plane_error(bn, bp, tr[name])
        lines.append(f"  {name:8s}  {', '.join(mine) or 'none':33s}  {cand:26s}  {be * 100:4.1f} / {bang:4.1f}")
    lines.append("  the gravity prior's planes, scored over all channels (resolved: margin >= 1.4):")
    lines.append("  surface   nearest candidate: off cm  tilt deg  score   margin  resolved")
    for name in SURFACES:
        mine_g = [g for g in out["gravity"] if nearest(np.array(g["normal"]), tr) == name]
        if not mine_g:
            lines.append(f"  {name:8s}  none")
            continue
        errs = [(plane_error(np.array(g["normal"]), np.array(g["point"]), tr[name]), g) for g in mine_g]
        (e, ang), g = min(errs, key=lambda x: x[0][0])
        lines.append(
            f"  {name:8s}  {e * 100:22.1f}  {ang:8.1f}  {g['score']:6.1f}  {g['margin']:6.2f}  {g['resolved']}"
        )
    unresolved = sum(not p["resolved"] for p in out["planes"])
    lines.append(
        f"resolved planes off by more than 5 cm: {wrong} (target 0); unresolved reported: {unresolved}"
        f" (and {out['unresolved_left_off']} more, fewer channels)"
    )
    print("\n".join(lines))
    if args.record:
        record("real_rirs", "\n".join(lines))


if __name__ == "__main__":
    main()
