"""What a hand-off between processes costs on this machine, apart from the work itself.

Two figures behind the services' overhead (README, "Measured figures"):

1. The same CPU-bound job (a sweep's FFT convolution, 4 channels) timed back to
   back, after a 6 ms sleep, and after a 6 ms busy wait. A service waits idle for
   its request and then computes; on a shared virtual machine the work after an
   idle wait runs slower, in CPU time, than the same work back to back.
2. A Zenoh query answered with a small payload and with a 300 kB one (four RIRs
   of 0.1 s at 96 kHz, float64): between clients of a router, and between peers
   that the router introduced and that then link directly (as the services of
   ``deploy/rigs/sim.toml`` do); and the small one peer to peer after 25 ms of
   idling, a sweep's length, which is how a mission's queries come.

    python bench/handoff_costs.py
"""

from __future__ import annotations

import resource
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402
import zenoh  # noqa: E402

from roomhear_svc import transport  # noqa: E402
from roomhear_svc.measurement.sweep import Sweep, convolve  # noqa: E402
from roomhear_svc.runtime import keep_freed_buffers  # noqa: E402
from roomhear_svc.transport import wait_alive  # noqa: E402

RIR_BYTES = 4 * 9600 * 8


def _cpu_ms(f: Callable[[], object], n: int) -> tuple[float, float]:
    r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
    for _ in range(n):
        f()
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return (time.perf_counter() - t0) / n * 1e3, cpu / n * 1e3


def idle_penalty(n: int = 100) -> None:
    sweep = Sweep()
    h = np.random.default_rng(0).standard_normal((4, 9600))

    def job() -> None:
        convolve(h, sweep.signal, sweep)

    def spin() -> None:
        t = time.perf_counter()
        while time.perf_counter() - t < 0.006:
            pass

    job()
    _, base = _cpu_ms(job, n)
    _, after_sleep = _cpu_ms(lambda: (time.sleep(0.006), job()), n)
    _, after_spin = _cpu_ms(lambda: (spin(), job()), n)
    print("the same FFT job (4 x 9600 samples with a 1 s sweep), CPU ms per job:")
    print(f"  back to back {base:6.2f}   after a 6 ms sleep {after_sleep:6.2f}", end="")
    print(f"   after a 6 ms busy wait {after_spin - 6:6.2f} (the wait's own 6 ms taken off)")


def _zenoh(mode: str, endpoint: str) -> zenoh.Config:
    return transport.config(mode, [endpoint], ["tcp/127.0.0.1:0"] if mode == "peer" else None, wait=True)


def _serve(mode: str, endpoint: str) -> None:
    with transport.session(_zenoh(mode, endpoint)) as s:
        svc = transport.Service(s, "bench", "echo")
        big = bytes(RIR_BYTES)
        svc.serve("small", lambda p: b"{}")
        svc.serve("big", lambda p: transport.Answer(b"{}", big))
        svc.alive()
        time.sleep(120)


def round_trips(mode: str, n: int = 200) -> None:
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{sk.getsockname()[1]}"
    with transport.session(transport.config("router", listen=[endpoint])):  # the router, as `up` runs it
        server = subprocess.Popen([sys.executable, __file__, "--serve", mode, endpoint])
        try:
            with transport.session(_zenoh(mode, endpoint)) as s:
                if wait_alive(s, "bench", ["echo"], 30.0):
                    raise RuntimeError("the echo service did not start")
                if mode == "peer":
                    deadline = time.monotonic() + 10.0
                    while not s.info.peers_zid() and time.monotonic() < deadline:
                        time.sleep(0.05)  # the direct link follows the router's introduction
                for verb in ("small", "big"):
                    k = f"roomhear/bench/echo/{verb}"
                    transport.call_full(s, k)  # warm the route
                    wall, _ = _cpu_ms(lambda k=k: transport.call_full(s, k), n)
                    size = "2 bytes" if verb == "small" else f"{RIR_BYTES // 1000} kB"
                    how = "through the router," if mode == "client" else "peer to peer,"
                    print(f"  query {how:<19} reply of {size:>8}: {wall:5.2f} ms a round trip ({n} calls)")
                if mode == "peer":
                    k = "roomhear/bench/echo/small"
                    took = []
                    for _ in range(n):
                        time.sleep(0.025)
                        t = time.perf_counter()
                        transport.call_full(s, k)
                        took.append(time.perf_counter() - t)
                    wall = sum(took) / n * 1e3
                    print(f"  query {'peer to peer,':<19} reply of  2 bytes: {wall:5.2f} ms, each after 25 ms idle")
        finally:
            server.kill()
            server.wait()


def publish_cost(n: int = 2000) -> None:
    """The audio driver's ``audio/rirs`` publication when nobody subscribes: what every sweep pays for it."""
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{sk.getsockname()[1]}"
    with (
        transport.session(transport.config("router", listen=[endpoint])),
        transport.session(_zenoh("peer", endpoint)) as s,
    ):
        pub = s.declare_publisher("roomhear/bench/audio/rirs")
        time.sleep(0.3)
        data, head = bytes(RIR_BYTES), b"{}" * 80
        took = []
        for _ in range(n):
            t = time.perf_counter_ns()
            pub.put(data, attachment=head)
            took.append(time.perf_counter_ns() - t)
        took.sort()
        med, p90 = took[n // 2] / 1e3, took[int(0.9 * n)] / 1e3
        print(f"  a publication of {RIR_BYTES // 1000} kB, no subscriber: {med:5.1f} us (median), p90 {p90:.1f} us")


def main() -> None:
    if len(sys.argv) == 4 and sys.argv[1] == "--serve":
        _serve(sys.argv[2], sys.argv[3])
        return
    keep_freed_buffers()
    idle_penalty()
    print("Zenoh, a query to a service process and its reply:")
    round_trips("client")
    round_trips("peer")
    publish_cost()


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from record import main_recorded  # bench/record.py, beside this script

    main_recorded("handoff_costs", main)
