"""One mission through the Zenoh services and in one process: identical results, and their wall times.

The same room, start and seed both ways (6 x 5 m, planner paper); the services
run as `roomhear up` starts them (world, three drivers, planner, each its own
process, on loopback); start-up is not counted. Run:

    python bench/services_overhead.py [--fidelity sweep|rir] [--repeat N] [--record]

The ratio of the two is no longer a target (docs/performance.md): the overhead
is a nearly fixed few milliseconds a sweep (``bench/hop_trace.py``).

``--repeat N`` runs N pairs and reports each pair's ratio and their median: on a
shared virtual machine the same CPU-bound work varies by tens of per cent from
minute to minute, so one pair alone says little. The two sides take turns at
going first.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.demo_world import demo_audio, demo_world  # noqa: E402
from roomhear_svc.client import run as run_remote  # noqa: E402
from roomhear_svc.config import MissionConfig  # noqa: E402
from roomhear_svc.inprocess import sim_rig  # noqa: E402
from roomhear_svc.mission import run_mission  # noqa: E402
from roomhear_svc.runtime import keep_freed_buffers  # noqa: E402
from roomhear_svc.up import default_rig, running  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from record import main_recorded  # noqa: E402  (bench/record.py, beside this script)


def main() -> None:
    keep_freed_buffers()  # as every roomhear process does, so both sides run alike
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fidelity", choices=["sweep", "rir"], default="sweep")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rig", default=None, help="rig file (default deploy/rigs/sim.toml)")
    ap.add_argument("--repeat", type=int, default=1, help="pairs to run (each side first in every other one)")
    args = ap.parse_args()
    world, audio = demo_world(args.seed), demo_audio(args.fidelity)
    cfg = MissionConfig(seed=args.seed)
    ratios = []

    def in_one_process() -> tuple[dict[str, Any], float]:
        t = time.perf_counter()
        rig = sim_rig(world, audio)
        out = run_mission(rig.base, rig.arms, rig.audio, cfg, truth=rig.world.truth())
        return out, time.perf_counter() - t

    def through_the_services() -> tuple[dict[str, Any], float]:
        with running(args.rig or default_rig(), world, audio, ":memory:", announce=False) as endpoint:
            t = time.perf_counter()
            out = run_remote(endpoint, cfg)
            return out, time.perf_counter() - t

    for k in range(args.repeat):
        # Each side goes first in every other pair: whatever the order does to the second run
        # (the first one's memory, a neighbour's load ending) falls on both sides alike.
        if k % 2 == 0:
            (local, t_local), (remote, t_remote) = in_one_process(), through_the_services()
        else:
            (remote, t_remote), (local, t_local) = through_the_services(), in_one_process()
        same = remote["corners"] == local["corners"] and remote["measurements"] == local["measurements"]
        if k == 0:
            print(
                f"mission: 6 x 5 m, planner paper, fidelity {args.fidelity}, {local['stops']} stops, "
                f"{local['measurements']} sweeps"
            )
        ratios.append(t_remote / t_local)
        print(
            f"  run {k + 1}: in one process {t_local:6.1f} s, through the services {t_remote:6.1f} s, "
            f"ratio {ratios[-1]:.2f}; identical results: {same}"
        )
    print(f"  ratio: {statistics.median(ratios):.2f} (median of {len(ratios)}; no target)")


if __name__ == "__main__":
    main_recorded("services_overhead", main)
