"""Noise the simulated device draws ahead of need: the same bits as drawn on demand, and actually used.

It only moves work off the sweep's critical path through the services
(bench/services_overhead.py), so every RIR must equal what a device without it returns.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

from drivers.audio.backends.sim import in_idle_thread
from roomhear_svc.contracts.messages import MeasureRequest
from roomhear_svc.inprocess import sim_rig

WORLD = {"room": {"corners": [[0, 0], [7, 0], [7, 5], [0, 5]]}, "start": [3.0, 2.0], "seed": 4, "engine": "fast"}


def test_noise_drawn_ahead_is_the_noise_each_sweep_would_draw():
    """The same sweeps, one device drawing ahead and one not: equal RIRs bit for bit, including after
    a sweep the device did not hear (its seed was not the one drawn) and an averaged request."""

    def rig(draw_ahead: bool):
        r = sim_rig(WORLD, {"fidelity": "sweep", "snr_db": 20.0, "draw_ahead": draw_ahead})
        r.world.set_arms(0.2, np.full(4, 0.4))
        return r

    ahead, plain = rig(True), rig(False)
    req = MeasureRequest(rir_length_s=0.05)
    heard: dict[str, list[np.ndarray]] = {"ahead": [], "plain": []}
    for step in ["sweep", "sweep", "arms", "sweep", "unheard", "sweep", "averaged", "sweep"]:
        for name, r in (("ahead", ahead), ("plain", plain)):
            if step == "arms":
                r.world.set_arms(1.1, np.full(4, 0.45))
            elif step == "unheard":
                r.world.render_measurement(0.05)  # a sweep outside this device: the next seed moves on
            else:
                r.audio.wait_ahead(30.0)  # let the idle thread finish, however busy the machine
                m = r.audio.measure(req.model_copy(update={"averages": 3}) if step == "averaged" else req)
                heard[name].append(m.rirs)
    assert len(heard["ahead"]) == 6
    assert all(np.array_equal(a, b) for a, b in zip(heard["ahead"], heard["plain"], strict=True))
    # drawn ahead: every sweep after the first but the one after the unheard sweep
    assert ahead.audio.drawn_ahead == 4 and plain.audio.drawn_ahead == 0


def test_a_sweep_whose_noise_is_not_ready_draws_its_own(monkeypatch):
    """An idle-priority thread starved by a busy machine is not waited for: the sweep draws its noise
    itself, the same bits, without stalling until the machine is idle."""
    import drivers.audio.backends.sim as sim_audio

    monkeypatch.setattr(sim_audio, "in_idle_thread", lambda name, work: None)  # the thread never runs
    rigs = [sim_rig(WORLD, {"fidelity": "sweep", "snr_db": 20.0, "draw_ahead": d}) for d in (True, False)]
    req = MeasureRequest(rir_length_s=0.05)
    for _ in range(3):
        a, b = (r.audio.measure(req) for r in rigs)
        assert np.array_equal(a.rirs, b.rirs)
    assert not rigs[0].audio.wait_ahead(0.1)  # asked for, never drawn
    assert rigs[0].audio.drawn_ahead == 0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SCHED_IDLE is Linux's")
def test_idle_priority_is_the_calling_threads_alone():
    seen: list[int] = []
    in_idle_thread("probe", lambda: seen.append(os.sched_getscheduler(0))).join(5.0)
    assert seen == [os.SCHED_IDLE]
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
