"""Rerun the trials of an earlier ``roomhear eval`` that a change could have affected, and compare.

A 1000-trial table costs minutes to tens of minutes; a planner change that can only act after the
third stop cannot change a trial that closed at its third. This reruns the trials with more than
``--min-stops`` stops from a ``trials.jsonl`` (each with its own seed, sample rate and fidelity) on the
code as it is now, and prints how many came out identical (success, reason, stops, errors) and the
ones that did not, so a table can be carried over, or must be rerun, on evidence.

Usage: python bench/retrial.py OUT/trials.jsonl [--min-stops 3] [--jobs 2] [--record]
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from record import record  # noqa: E402

from roomhear_svc.montecarlo import FS, run_trial  # noqa: E402

COMPARED = ("success", "reason", "stops", "measurements", "side_error_cm", "corner_error_cm", "height_error_cm")


def rerun(row: dict[str, Any]) -> dict[str, Any]:
    fs = float(row["spec"]["world"].get("fs_hz", FS))
    fidelity = row["spec"]["audio"]["fidelity"]
    return run_trial(row["scenario"], row["planner"], row["index"], row["seed"], fidelity, fs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trials", type=Path)
    ap.add_argument("--min-stops", type=int, default=3, help="rerun the trials with more stops than this")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--record", action="store_true", help="write the block into docs/benchmarks.md")
    args = ap.parse_args()
    rows = [json.loads(line) for line in args.trials.read_text().splitlines() if line.strip()]
    picked = [r for r in rows if r["stops"] > args.min_stops]
    with ProcessPoolExecutor(args.jobs) as pool:
        again = list(pool.map(rerun, picked))
    changed = [(a, b) for a, b in zip(picked, again, strict=True) if any(a.get(k) != b.get(k) for k in COMPARED)]
    head = rows[0] if rows else {"scenario": "?", "planner": "?"}
    lines = [
        f"{args.trials}: {head['scenario']} / {head['planner']}, {len(rows)} trials;"
        f" {len(picked)} with more than {args.min_stops} stops rerun: {len(picked) - len(changed)} identical,"
        f" {len(changed)} changed"
    ]
    for a, b in changed:
        lines.append(
            f"  #{a['index']} seed {a['seed']}: success {a['success']} -> {b['success']}, stops {a['stops']} -> "
            f"{b['stops']}, corner max {max(a['corner_error_cm'] or [0]):.4f} -> {max(b['corner_error_cm'] or [0]):.4f}"
            f" cm; reason now: {b['reason']}"
        )
    text = "\n".join(lines)
    print(text)
    if args.record:
        record(f"retrial {head['scenario']} {head['planner']}", text)


if __name__ == "__main__":
    main()
