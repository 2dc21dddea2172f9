"""Work the simulator does ahead of need: the same bits as done on demand, and it is actually used.

Through the services the world renders an arm setting's RIRs once the move is answered, and
the simulated device draws the next sweep's noise while it waits; both only move work off the
sweep's critical path (bench/services_overhead.py), so everything they return must equal what
a simulator without them returns.
"""

from __future__ import annotations

import os
import sys
import threading
import time

import numpy as np
import pytest

import sim.world as world_module
from drivers.audio.backends.sim import in_idle_thread
from drivers.world.client import WorldClient
from drivers.world.service import serve_world
from roomhear_svc import transport
from roomhear_svc.contracts.messages import MeasureRequest
from roomhear_svc.inprocess import sim_rig
from sim.world import create as create_world
from tests.services import free_port

WORLD = {"room": {"corners": [[0, 0], [7, 0], [7, 5], [0, 5]]}, "start": [3.0, 2.0], "seed": 4, "engine": "fast"}


@pytest.fixture
def renders(monkeypatch):
    """How many times the world has actually computed RIRs (cache misses)."""
    calls = [0]
    real = world_module.render_rirs

    def counted(*a, **k):
        calls[0] += 1
        return real(*a, **k)

    monkeypatch.setattr(world_module, "render_rirs", counted)
    return calls


def test_a_prepared_render_is_the_render_it_prepares_for(renders):
    """Prepared or not, every render returns the same RIRs and the same noise seeds; a render after a
    preparation is never computed again, and preparing hears nothing (the sweep count stays)."""
    ahead, plain = create_world(WORLD), create_world(WORLD)
    steps = [
        ("arms", 0.3, 0.3),
        ("arms, no sweep", 0.9, 0.3),  # prepared for a sweep that never comes
        ("arms", 0.3, 0.3),  # back where the last sweep was: its tail, not a new one
        ("move", 0.4, 0.0),  # the base moves after the preparation: rendered afresh
        ("arms", 1.5, 0.4),
    ]
    for w in (ahead, plain):
        w.render_measurement(0.05)
    for kind, a, b in steps:
        for w in (ahead, plain):
            if kind == "move":
                w.move(a, b, 0.0)
            else:
                assert w.set_arms(a, np.full(4, b))
        if kind != "move":
            heard = ahead.renders
            ahead.prepare(0.05)
            assert ahead.renders == heard
        if kind == "arms, no sweep":
            continue
        want = plain.render_measurement(0.05, 2)
        computed = renders[0]
        got = ahead.render_measurement(0.05, 2)
        assert renders[0] == computed + (kind == "move")
        assert np.array_equal(got.rirs, want.rirs) and np.array_equal(got.direct_peak, want.direct_peak)
        assert got.noise_keys == want.noise_keys


def test_the_prepared_render_is_not_computed_again(renders):
    w = create_world(WORLD)
    w.render(0.05)
    assert w.set_arms(0.7, np.full(4, 0.35))
    w.prepare(0.05)
    n = renders[0]
    w.render(0.05)
    assert renders[0] == n
    w.prepare(0.1)  # another length: prepared too, and the render of the old one computes again
    w.render(0.05)
    assert renders[0] == n + 2


def test_noise_drawn_ahead_is_the_noise_each_sweep_would_draw():
    """The same sweeps, one device drawing ahead and one not: equal RIRs bit for bit, including after
    a sweep the device did not hear (its seed was not the one drawn) and an averaged request."""

    def rig():
        r = sim_rig(WORLD, {"fidelity": "sweep", "snr_db": 20.0})
        r.world.set_arms(0.2, np.full(4, 0.4))
        return r

    ahead, plain = rig(), rig()
    plain.audio._draw_ahead = lambda *_: None  # type: ignore[method-assign]
    req = MeasureRequest(rir_length_s=0.05)
    for step in ["sweep", "sweep", "arms", "sweep", "unheard", "sweep", "averaged", "sweep"]:
        for r in (ahead, plain):
            if step == "arms":
                r.world.set_arms(1.1, np.full(4, 0.45))
            elif step == "unheard":
                r.world.render_measurement(0.05)  # a sweep outside this device: the next seed moves on
            else:
                m = r.audio.measure(req.model_copy(update={"averages": 3}) if step == "averaged" else req)
                r.got = [*getattr(r, "got", []), m.rirs]
    assert all(np.array_equal(a, b) for a, b in zip(ahead.got, plain.got, strict=True))
    # drawn ahead: every sweep after the first but the one after the unheard sweep
    assert ahead.audio.drawn_ahead == 4 and plain.audio.drawn_ahead == 0


def test_the_world_service_prepares_the_render_that_follows_an_arm_move(renders):
    ep = f"tcp/127.0.0.1:{free_port()}"
    world, twin = create_world(WORLD), create_world(WORLD)
    with (
        transport.session(transport.config("router", listen=[ep])) as srv,
        transport.session(transport.config("client", [ep])) as cli,
    ):
        svc = serve_world(srv, "la", world)
        try:
            time.sleep(0.2)
            client = WorldClient(cli, "la")
            first = client.render_measurement(0.05)
            assert client.set_arms(0.8, np.full(4, 0.3))
            deadline = time.monotonic() + 10.0
            while renders[0] < 2 and time.monotonic() < deadline:  # the preparation, after the reply
                time.sleep(0.01)
            assert renders[0] == 2
            second = client.render_measurement(0.05)
            assert renders[0] == 2  # served from the preparation
        finally:
            svc.close()
    twin.render_measurement(0.05)
    twin.set_arms(0.8, np.full(4, 0.3))
    want = twin.render_measurement(0.05)
    assert np.array_equal(first.rirs, create_world(WORLD).render(0.05)[0])
    assert np.array_equal(second.rirs, want.rirs) and second.noise_keys == want.noise_keys


@pytest.mark.parametrize("inline", [False, True], ids=["worker", "inline"])
def test_work_after_a_reply_runs_once_the_reply_is_out_and_its_fault_only_logs(inline, capfd):
    ep = f"tcp/127.0.0.1:{free_port()}"
    gate, ran = threading.Event(), threading.Event()

    def after() -> None:
        gate.wait(5.0)  # held until the asker has its answer: the reply cannot wait for this
        ran.set()

    def boom() -> None:
        raise RuntimeError("after-work failed")

    with transport.session(transport.config("router", listen=[ep])) as s:
        svc = transport.Service(s, "la", "echo")
        svc.serve("slow", lambda p: transport.Answer(p, then=after), inline=inline)
        svc.serve("bad", lambda p: transport.Answer(p, then=boom), inline=inline)
        try:
            assert transport.call(s, "roomhear/la/echo/slow", b"hi", 5.0) == b"hi"
            assert not ran.is_set()
            gate.set()
            assert ran.wait(5.0)
            for _ in range(2):  # the failure is logged and the verb keeps answering
                assert transport.call(s, "roomhear/la/echo/bad", b"x", 5.0) == b"x"
        finally:
            svc.close()
    assert "after-work failed" in capfd.readouterr().err


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SCHED_IDLE is Linux's")
def test_idle_priority_is_the_calling_threads_alone():
    seen: list[int] = []
    in_idle_thread("probe", lambda: seen.append(os.sched_getscheduler(0))).join(5.0)
    assert seen == [os.SCHED_IDLE]
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
