"""Print the README's Monte-Carlo table from the summaries `bench/montecarlo.sh` wrote.

Run: python bench/table.py [OUT_DIR [IMG_DIR]]   (with IMG_DIR: also the overlaid histograms)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def fmt(x: float | None, spec: str = ".4f") -> str:
    return "-" if x is None else format(x, spec)


def main() -> None:
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "out/eval")
    print(
        "| scenario | planner | trials | success | dimension error cm: median / mean / p95 / max | corner error cm p95 "
        "| stops: median / mean / p95 / max | sweeps median | rig time median / p95 | compute s/trial |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for scen in ("fixed", "random", "polygon", "noisy"):
        for planner in ("paper", "fast"):
            f = out / f"{scen}-{planner}" / "summary.json"
            if not f.exists():
                print(f"| {scen} | {planner} | not run | | | | | | | |")
                continue
            st = json.loads(f.read_text())["planners"][planner]
            de, ce, sp = st["dimension_error_cm"], st["corner_error_cm"], st["stops"]
            rt, sw, ct = st["rig_time_s"], st["sweeps"], st["compute_time_s"]
            print(
                f"| {scen} | {planner} | {st['trials']} | {st['success_rate'] * 100:.1f} % | "
                f"{fmt(de['median'])} / {fmt(de['mean'])} / {fmt(de['p95'])} / {fmt(de['max'])} | {fmt(ce['p95'])} | "
                f"{fmt(sp['median'], '.0f')} / {fmt(sp['mean'], '.1f')} / {fmt(sp['p95'], '.1f')} / "
                f"{fmt(sp['max'], '.0f')} | {fmt(sw['median'], '.0f')} | "
                f"{fmt(rt['median'] and rt['median'] / 60, '.1f')} / {fmt(rt['p95'] and rt['p95'] / 60, '.1f')} min | "
                f"{fmt(ct['mean'], '.2f')} |"
            )


def overlays(out: Path, img: Path) -> None:
    """errors and steps histograms per scenario, both planners overlaid (densities: trial counts differ)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from roomhear_svc.plots import plt

    img.mkdir(parents=True, exist_ok=True)
    for scen in ("fixed", "random", "polygon", "noisy"):
        fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
        for planner in ("paper", "fast"):
            f = out / f"{scen}-{planner}" / "summary.json"
            if not f.exists():
                continue
            rows = json.loads(f.read_text())["rows"]
            key = "corner_error_cm" if scen == "polygon" else "side_error_cm"
            errs = [e for r in rows if r["success"] for e in r[key]]
            if errs:
                axes[0].hist(errs, bins=40, density=True, alpha=0.6, label=f"{planner} ({len(rows)} trials)")
            axes[1].hist([r["stops"] for r in rows], bins=range(0, 102, 2), density=True, alpha=0.6, label=planner)
        axes[0].set_xlabel("corner error (cm)" if scen == "polygon" else "dimension error (cm)")
        axes[1].set_xlabel("robot steps (stops) to finish")
        for ax in axes:
            ax.set_ylabel("density")
            ax.legend(fontsize=8)
        fig.suptitle(f"scenario {scen}")
        fig.tight_layout()
        fig.savefig(img / f"eval-{scen}.png", dpi=90)
        plt.close(fig)


if __name__ == "__main__":
    main()
    if len(sys.argv) > 2:
        overlays(Path(sys.argv[1]), Path(sys.argv[2]))
