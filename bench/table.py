"""Print the Monte-Carlo tables from the summaries `bench/montecarlo.sh` (flat) or `bench/montecarlo3d.sh` wrote.

Run: python bench/table.py [OUT_DIR [IMG_DIR]] [--record]   (IMG_DIR: also the flat world's overlaid histograms)
     python bench/table.py --3d [OUT_DIR] [--record]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from roomhear_svc.montecarlo import wrong_success  # noqa: E402


def fmt(x: float | None, spec: str = ".4f") -> str:
    return "-" if x is None else format(x, spec)


def main(out: Path) -> str:
    lines = [
        "| scenario | planner | trials | success | dimension error cm: median / mean / p95 / max | corner error cm p95 "
        "| stops: median / mean / p95 / max | sweeps median | rig time median / p95 | compute s/trial "
        "| wrong successes |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    runs = [(scen, planner) for scen in ("fixed", "random", "polygon", "noisy") for planner in ("paper", "fast")]
    for scen, planner in [*runs, ("lshape", "fast"), ("floorplan", "fast")]:
        f = out / f"{scen}-{planner}" / "summary.json"
        if not f.exists():
            lines.append(f"| {scen} | {planner} | not run | | | | | | | | |")
            continue
        summary = json.loads(f.read_text())
        st = summary["planners"][planner]
        wrong = sum(wrong_success(r) for r in summary["rows"] if r["planner"] == planner)
        de, ce, sp = st["dimension_error_cm"], st["corner_error_cm"], st["stops"]
        rt, sw, ct = st["rig_time_s"], st["sweeps"], st["compute_time_s"]
        lines.append(
            f"| {scen} | {planner} | {st['trials']} | {st['success_rate'] * 100:.1f} % | "
            f"{fmt(de['median'])} / {fmt(de['mean'])} / {fmt(de['p95'])} / {fmt(de['max'])} | {fmt(ce['p95'])} | "
            f"{fmt(sp['median'], 'g')} / {fmt(sp['mean'], '.1f')} / {fmt(sp['p95'], '.1f')} / "
            f"{fmt(sp['max'], '.0f')} | {fmt(sw['median'], '.0f')} | "
            f"{fmt(rt['median'] and rt['median'] / 60, '.1f')} / {fmt(rt['p95'] and rt['p95'] / 60, '.1f')} min | "
            f"{fmt(ct['mean'], '.2f')} | {wrong} |"
        )
    return "\n".join(lines)


def overlays(out: Path, img: Path) -> None:
    """errors and steps histograms per scenario, both planners overlaid (fractions: trial counts differ)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from roomhear_svc.plots import plt

    img.mkdir(parents=True, exist_ok=True)
    for scen in ("fixed", "random", "polygon", "noisy"):
        fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
        found = {p: out / f"{scen}-{p}" / "summary.json" for p in ("paper", "fast")}
        runs = {p: json.loads(f.read_text())["rows"] for p, f in found.items() if f.exists()}
        top = max((r["stops"] for rows in runs.values() for r in rows), default=100)
        bins = range(0, max(102, top + 2 * (top // 100 + 1)), 2 * (top // 100 + 1))  # the stop budget shown whole
        key = "corner_error_cm" if scen == "polygon" else "side_error_cm"
        errs = {p: np.array([e for r in rows if r["success"] for e in r[key]]) for p, rows in runs.items()}
        seen = np.concatenate([e[e > 0] for e in errs.values()] or [np.ones(1)])
        floor = float(seen.min()) if seen.size else 1.0  # no success anywhere: nothing to draw on the left
        # Log-spaced bins shared by both planners: their errors differ by orders of magnitude.
        ebins = np.geomspace(floor, seen.max() * 1.0001, 41) if seen.size and floor < seen.max() else 40
        for planner, rows in runs.items():
            e = np.maximum(errs[planner], floor)
            if e.size:
                w = np.full(e.size, 1.0 / e.size)
                axes[0].hist(e, bins=ebins, weights=w, alpha=0.6, label=f"{planner} ({len(rows)} trials)")
            axes[1].hist([r["stops"] for r in rows], bins=bins, density=True, alpha=0.6, label=planner)
        axes[0].set_xscale("log")
        axes[0].set_xlabel("corner error (cm)" if scen == "polygon" else "dimension error (cm)")
        axes[0].set_ylabel(f"fraction of successful trials' {'corners' if scen == 'polygon' else 'sides'}")
        axes[1].set_xlabel("robot steps (stops) to finish")
        axes[1].set_ylabel("density")
        for ax in axes:
            ax.legend(fontsize=8)
        fig.suptitle(f"scenario {scen}")
        fig.tight_layout()
        fig.savefig(img / f"eval-{scen}.png", dpi=90)
        plt.close(fig)


RUNS_3D = (
    ("fixed3d", "fast", "fixed3d-fast"),
    ("random3d", "fast", "random3d-fast"),
    ("random3d", "fast", "random3d-48k-fast"),
    ("polygon3d", "fast", "polygon3d-fast"),
    ("noisy3d", "fast", "noisy3d-fast"),
    ("real3d", "fast", "real3d-fast"),
    ("furnished3d", "fast", "furnished3d-fast"),
    ("fixed3d", "paper", "fixed3d-paper"),
    ("random3d", "paper", "random3d-paper"),
)


def table_3d(out: Path) -> str:
    rows = [
        "| scenario | planner | fs kHz | trials | success | dimension error cm p95 / max | corner error cm p95 "
        "| height error cm p95 / max | stops median / p95 | rig time median | compute s/trial | wrong successes |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for scen, planner, name in RUNS_3D:
        f = out / name / "summary.json"
        if not f.exists():
            continue
        summary = json.loads(f.read_text())
        st = summary["planners"][planner]
        de, ce, he, sp = st["dimension_error_cm"], st["corner_error_cm"], st["height_error_cm"], st["stops"]
        rt, ct = st["rig_time_s"], st["compute_time_s"]
        rows.append(
            f"| {scen} | {planner} | {summary.get('fs_hz', 96_000) / 1000:g} | {st['trials']} | "
            f"{st['success_rate'] * 100:.1f} % | {fmt(de['p95'])} / {fmt(de['max'])} | {fmt(ce['p95'])} | "
            f"{fmt(he['p95'])} / {fmt(he['max'])} | {fmt(sp['median'], 'g')} / {fmt(sp['p95'], '.1f')} | "
            f"{fmt(rt['median'] and rt['median'] / 60, '.1f')} min | {fmt(ct['mean'], '.2f')} | "
            f"{sum(wrong_success(r) for r in summary['rows'] if r['planner'] == planner)} |"
        )
    return "\n".join(rows)


if __name__ == "__main__":
    if "--3d" in sys.argv:
        args = [a for a in sys.argv[1:] if not a.startswith("--")]
        text = table_3d(Path(args[0] if args else "out/eval3d"))
        print(text)
        if "--record" in sys.argv:
            from record import record  # bench/record.py, beside this script

            out = Path(args[0] if args else "out/eval3d")
            env = "" if any(out.glob("*-paper")) else "PAPER_TRIALS=0 "  # the paper's rows left out: say so
            command = f"{env}bash bench/montecarlo3d.sh OUT && python bench/table.py --3d OUT --record"
            record("montecarlo3d", text, command)
    else:
        args = [a for a in sys.argv[1:] if not a.startswith("--")]
        text = main(Path(args[0] if args else "out/eval"))
        print(text)
        if len(args) > 1:
            overlays(Path(args[0]), Path(args[1]))
        if "--record" in sys.argv:
            from record import record

            out = Path(args[0] if args else "out/eval")
            env = "" if any(out.glob("*-paper")) else "PAPER_TRIALS=0 "  # the paper's rows left out: say so
            record("montecarlo", text, f"{env}bash bench/montecarlo.sh OUT && python bench/table.py OUT --record")
