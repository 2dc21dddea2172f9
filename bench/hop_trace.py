"""Where a sweep's time goes between the processes: the demo's mission through the services, traced.

Runs the mission of `make demo` (6 x 5 m, planner paper, fidelity sweep) through
the services that ``roomhear up`` starts, with ``ROOMHEAR_TRACE`` set: every
process logs each query it sends and serves (``roomhear_svc.transport.trace``).
The logs are merged on the machine's monotonic clock and each sweep is followed
from the planner's arm move to its measurement's reply, step by step: a hop
between two processes, or the work inside one. Run:

    python bench/hop_trace.py [--keep DIR] [--record]

The figure with a budget is the hops' overhead per sweep at the medians (5 ms on
a 2-core machine; docs/performance.md).

Tracing costs a few microseconds an event (one buffered line), ~20 a sweep.
"""

from __future__ import annotations

import argparse
import bisect
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.demo_world import demo_audio, demo_world  # noqa: E402
from roomhear_svc import transport  # noqa: E402
from roomhear_svc.client import run as run_remote  # noqa: E402
from roomhear_svc.config import MissionConfig  # noqa: E402
from roomhear_svc.runtime import keep_freed_buffers  # noqa: E402
from roomhear_svc.up import default_rig, running  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from record import main_recorded  # noqa: E402  (bench/record.py, beside this script)

# One sweep, in order: (event, verb) and what the time up to the next step is spent on.
CHAIN = [
    (("ask", "arms/set"), "planner -> arms driver: the arm move's query"),
    (("in", "arms/set"), "arms driver: Zenoh's thread hands it to its worker"),
    (("start", "arms/set"), "arms driver: the command checked, the world asked"),
    (("ask", "sim/set_arms"), "arms driver -> world"),
    (("start", "sim/set_arms"), "world: the arms set"),
    (("end", "sim/set_arms"), "world -> arms driver: the reply"),
    (("answered", "sim/set_arms"), "arms driver: the state made"),
    (("end", "arms/set"), "arms driver -> planner: the reply"),
    (("answered", "arms/set"), "planner: the measure request made"),
    (("ask", "audio/measure"), "planner -> audio driver: the measure query"),
    (("in", "audio/measure"), "audio driver: Zenoh's thread hands it to its worker"),
    (("start", "audio/measure"), "audio driver: the request checked, the world asked"),
    (("ask", "sim/render"), "audio driver -> world"),
    (("start", "sim/render"), "world: the RIRs rendered"),
    (("end", "sim/render"), "world -> audio driver: the RIRs"),
    (("answered", "sim/render"), "audio driver: sweep, noise, checks, deconvolution"),
    (("end", "audio/measure"), "audio driver -> planner: the RIRs"),
    (("answered", "audio/measure"), "planner: noise level, next arm setting, direct paths"),
]
HOPS = {i for i, (_, what) in enumerate(CHAIN) if "->" in what}  # from one process to another


def load(d: Path, robot: str) -> dict[tuple[str, str], list[int]]:
    """Each (event, verb) of ``robot``'s keys: its times (ns), sorted."""
    prefix = f"roomhear/{robot}/"
    out: dict[tuple[str, str], list[int]] = {}
    for f in d.glob("*.trace"):
        for line in f.read_text().splitlines():
            t, event, key = line.split(" ", 3)[:3]
            if key.startswith(prefix):
                out.setdefault((event, key[len(prefix) :]), []).append(int(t))
    for v in out.values():
        v.sort()
    return out


def sweeps(ev: dict[tuple[str, str], list[int]]) -> list[list[int]]:
    """Each sweep's times at the chain's steps, the next arm move's query last.

    A step is the first event of its kind after the previous step. Left out: a sweep whose
    chain does not close before the next arm move, and the last of a stop (a base move
    comes between it and the next arm move).
    """
    starts = ev.get(CHAIN[0][0], [])
    moves = ev.get(("ask", "base/move"), [])
    pos: dict[tuple[str, str], int] = {}  # per step: where the last sweep's search stopped
    out = []
    for n, t0 in enumerate(starts[:-1]):
        t_next, row, t = starts[n + 1], [t0], t0
        for step, _ in CHAIN[1:]:
            times = ev.get(step, [])
            i = pos.get(step, 0)
            while i < len(times) and times[i] < t:
                i += 1
            pos[step] = i
            if i == len(times) or times[i] > t_next:
                break
            t = times[i]
            row.append(t)
        else:
            if bisect.bisect(moves, t) == bisect.bisect(moves, t_next):
                out.append(row + [t_next])
    return out


def main() -> None:
    keep_freed_buffers()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--keep", help="write the trace files here (default: a temporary directory)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(args.keep or tmp)
        d.mkdir(parents=True, exist_ok=True)
        if any(d.glob("*.trace")):
            ap.error(f"--keep: {d} already holds traces (each process appends to its own file); give an empty one")
        os.environ[transport.TRACE_ENV] = str(d)  # the services inherit it from `up`
        with running(default_rig(), demo_world(1), demo_audio("sweep"), ":memory:", announce=False) as ep:
            t = time.perf_counter()
            res = run_remote(ep, MissionConfig(seed=1))
            wall = time.perf_counter() - t
        del os.environ[transport.TRACE_ENV]
        rows = sweeps(load(d, "rh1"))
    print(f"mission through the services: {wall:.1f} s, {res['measurements']} sweeps; {len(rows)} followed whole")
    print(f"  {'step':55s} {'median':>7s} {'mean':>7s} {'p90':>7s}  ms")
    total = {"hops": [0.0, 0.0], "inside": [0.0, 0.0]}
    for i, (_, what) in enumerate(CHAIN):
        d_ms = sorted((r[i + 1] - r[i]) / 1e6 for r in rows)
        med, mean, p90 = statistics.median(d_ms), statistics.fmean(d_ms), d_ms[int(0.9 * len(d_ms))]
        total["hops" if i in HOPS else "inside"][0] += med
        total["hops" if i in HOPS else "inside"][1] += mean
        print(f"  {what:55s} {med:7.2f} {mean:7.2f} {p90:7.2f}")
    cycle = [(r[-1] - r[0]) / 1e6 for r in rows]
    print(f"  {'a sweep, arm move to arm move':55s} {statistics.median(cycle):7.2f} {statistics.fmean(cycle):7.2f}")
    print(
        f"  between processes ({len(HOPS)} hops): {total['hops'][0]:.2f} ms a sweep at the medians "
        f"(budget 5), {total['hops'][1]:.2f} at the means; inside them: {total['inside'][0]:.2f} / "
        f"{total['inside'][1]:.2f}"
    )


if __name__ == "__main__":
    main_recorded("hop_trace", main)
