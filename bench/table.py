"""Print the README's Monte-Carlo table from the summaries `bench/montecarlo.sh` wrote.

Run: python bench/table.py [OUT_DIR]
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


if __name__ == "__main__":
    main()
