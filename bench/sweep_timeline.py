"""Where a sweep's time goes, from the planner's side: in one process and through the services.

The demo's mission (6 x 5 m, planner paper, fidelity sweep) runs twice with the
planner in this process: on the in-process sim backends, then on Zenoh proxies
of the services that ``roomhear up`` starts (the planner service is not used:
this process plays it, as a peer on sim.toml's settings). Each call the mission
makes is timed: the arm move, the measurement, the analysis of one arm setting,
and the main thread's wait for the acquisition. Run:

    python bench/sweep_timeline.py
"""

from __future__ import annotations

import collections
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.demo_world import demo_audio, demo_world  # noqa: E402
from roomhear_svc import mission, transport  # noqa: E402
from roomhear_svc.config import MissionConfig  # noqa: E402
from roomhear_svc.contracts.rig import load_rig  # noqa: E402
from roomhear_svc.inprocess import sim_rig  # noqa: E402
from roomhear_svc.proxies import ArmsProxy, AudioProxy, BaseProxy  # noqa: E402
from roomhear_svc.runtime import keep_freed_buffers  # noqa: E402
from roomhear_svc.transport import wait_alive  # noqa: E402
from roomhear_svc.up import default_rig, running  # noqa: E402
from roomhear_svc.watch import DriverWatch  # noqa: E402

Totals = collections.defaultdict[str, list[float]]


def timed(totals: Totals, name: str, f: Any) -> Any:
    def g(*a: Any, **k: Any) -> Any:
        t = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            totals[name].append(time.perf_counter() - t)

    return g


def run(label: str, base: Any, arms: Any, audio: Any, cfg: MissionConfig) -> None:
    totals: Totals = collections.defaultdict(list)
    arms.set = timed(totals, "arm move", arms.set)
    audio.measure = timed(totals, "measurement", audio.measure)
    saved = mission.configuration
    mission.configuration = timed(totals, "analysis", saved)
    try:
        t = time.perf_counter()
        mission.run_mission(base, arms, audio, cfg)
        wall = time.perf_counter() - t
    finally:
        mission.configuration = saved
    n = len(totals["measurement"])
    print(f"{label}: {wall:5.1f} s for {n} sweeps, {wall / n * 1e3:5.1f} ms a sweep")
    for name in ("arm move", "measurement", "analysis"):
        v = sorted(totals[name])
        mid, p90 = v[len(v) // 2], v[int(0.9 * len(v))]
        print(
            f"  {name:12s} {sum(v) / len(v) * 1e3:6.2f} ms a call ({len(v)} calls; "
            f"median {mid * 1e3:.2f}, p90 {p90 * 1e3:.2f})"
        )


def main() -> None:
    keep_freed_buffers()
    world, audio = demo_world(1), demo_audio("sweep")
    cfg = MissionConfig(seed=1)
    rig = sim_rig(world, audio)
    run("in one process", rig.base, rig.arms, rig.audio, cfg)
    z = load_rig(default_rig()).zenoh
    with (
        running(default_rig(), world, audio, ":memory:", announce=False) as ep,
        transport.session(transport.config(z.mode, [ep], z.listen)) as s,
    ):
        if wait_alive(s, "rh1", ["sim", "base", "arms", "audio"], 30.0):
            raise RuntimeError("the services did not start")
        watch = DriverWatch(s, "rh1")
        try:
            proxies = BaseProxy(s, "rh1", watch=watch), ArmsProxy(s, "rh1", watch=watch)
            run("through the services", *proxies, AudioProxy(s, "rh1", watch=watch), cfg)
        finally:
            watch.close()


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from record import main_recorded  # bench/record.py, beside this script

    main_recorded("sweep_timeline", main)
