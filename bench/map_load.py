"""Map reads under load: 4 clients at 1000 queries/s in total during a mission through the services.

The same mission runs twice through `roomhear up` on the sim rig: once alone,
once while four client sessions (each its own Zenoh session, as four users
would be) query ``roomhear/<robot>/map`` at 250 Hz each, open loop (a late
query does not push the next one back). Prints the achieved query rate, the
latency p50/p99/max and whether the mission's result is unchanged. Run:

    python bench/map_load.py [--clients 4] [--rate 1000] [--fidelity rir|sweep]
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.demo_world import demo_audio, demo_world  # noqa: E402
from roomhear_svc import transport  # noqa: E402
from roomhear_svc.client import run as run_remote  # noqa: E402
from roomhear_svc.config import MissionConfig  # noqa: E402
from roomhear_svc.runtime import keep_freed_buffers  # noqa: E402
from roomhear_svc.up import default_rig, running  # noqa: E402


def reader(endpoint: str, rate_hz: float, stop: threading.Event, lat: list[float], errors: list[str]) -> None:
    with transport.session(transport.config("client", [endpoint])) as s:
        period = 1.0 / rate_hz
        nxt = time.perf_counter()
        while not stop.is_set():
            t = time.perf_counter()
            try:
                transport.call(s, "roomhear/rh1/map", b"", 2.0)
                lat.append(time.perf_counter() - t)
            except (transport.NoReply, transport.RemoteError) as exc:
                errors.append(str(exc))
            nxt += period
            wait = nxt - time.perf_counter()
            if wait > 0:
                time.sleep(wait)


def main() -> None:
    keep_freed_buffers()  # as every roomhear process does, so both sides run alike
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clients", type=int, default=4)
    ap.add_argument("--rate", type=float, default=1000.0, help="queries per second, all clients together")
    ap.add_argument("--fidelity", choices=["sweep", "rir"], default="sweep")
    ap.add_argument("--planner", default="paper")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    world, audio = demo_world(args.seed), demo_audio(args.fidelity)
    cfg = MissionConfig(seed=args.seed, planner=args.planner)
    with running(default_rig(), world, audio, ":memory:", announce=False) as ep:
        t = time.perf_counter()
        alone = run_remote(ep, cfg)
        t_alone = time.perf_counter() - t
    with running(default_rig(), world, audio, ":memory:", announce=False) as ep:
        stop = threading.Event()
        lats: list[list[float]] = [[] for _ in range(args.clients)]
        errors: list[str] = []
        threads = [
            threading.Thread(target=reader, args=(ep, args.rate / args.clients, stop, lats[i], errors), daemon=True)
            for i in range(args.clients)
        ]
        for th in threads:
            th.start()
        time.sleep(1.0)  # the readers at their pace before the mission starts
        t = time.perf_counter()
        loaded = run_remote(ep, cfg)
        t_loaded = time.perf_counter() - t
        stop.set()
        for th in threads:
            th.join(5)
    lat = np.concatenate([np.asarray(x) for x in lats]) * 1000
    span = t_loaded + 1.0
    same = loaded["corners"] == alone["corners"] and loaded["measurements"] == alone["measurements"]
    print(
        f"mission: 6 x 5 m, planner {args.planner}, fidelity {args.fidelity}, {alone['stops']} stops, "
        f"{alone['measurements']} sweeps"
    )
    print(f"  alone:       {t_alone:6.1f} s")
    print(f"  under load:  {t_loaded:6.1f} s")
    print(
        f"  map reads: {args.clients} clients, asked {args.rate:.0f}/s, got {lat.size / span:.0f}/s "
        f"({lat.size} answered, {len(errors)} errors)"
    )
    print(f"  latency ms:  p50 {np.percentile(lat, 50):.2f}  p99 {np.percentile(lat, 99):.2f}  max {lat.max():.1f}")
    print(f"  result unchanged under load: {same} (success {loaded['success']})")


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from record import main_recorded  # bench/record.py, beside this script

    main_recorded("map_load", main)
