"""How roomhear uses the machine: freed measurement buffers reused, work ahead of need below normal priority."""

import os
import subprocess
import sys
import threading

import pytest

from roomhear_svc import mission
from roomhear_svc.config import MissionConfig
from roomhear_svc.inprocess import sim_rig
from roomhear_svc.runtime import BACKGROUND_NICE, background_executor

PROBE = """
import resource, sys, threading
import numpy as np
from roomhear_svc.runtime import keep_freed_buffers
applied = keep_freed_buffers() if sys.argv[1] == "keep" else False
def sweeps():  # what a driver's worker thread does at each measurement: a recording, its spectra
    for n in range(23):
        if n == 3:
            before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        rec = np.ones((4, 105_599))
        spec = np.fft.rfft(rec, 131_072)
        np.fft.irfft(spec * 2.0, 131_072).sum()
    print(applied, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
t = threading.Thread(target=sweeps)
t.start()
t.join()
"""


def _faults(mode: str) -> tuple[bool, int]:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True).stdout
    applied, faults = out.split()
    return applied == "True", int(faults)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_kept_buffers_are_reused_without_page_faults():
    applied, kept = _faults("keep")
    _, default = _faults("default")
    assert applied
    assert default > 20 * 500  # fresh blocks: each faults its pages in again (~1000 a sweep here)
    assert kept < default / 3  # reused from the heap


def _priority() -> int:
    return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="a thread of its own priority: Linux")
def test_background_work_runs_below_the_threads_that_wait_for_it():
    mine = _priority()
    with background_executor("test") as ex:
        theirs = ex.submit(_priority).result()
    assert theirs == min(mine + BACKGROUND_NICE, 19)
    assert _priority() == mine  # the caller keeps its own


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="a thread of its own priority: Linux")
def test_a_mission_analyses_its_echoes_below_the_acquisitions_priority(monkeypatch):
    seen: list[tuple[str, int]] = []
    real = mission.configuration

    def spy(*a, **k):
        seen.append((threading.current_thread().name, _priority()))
        return real(*a, **k)

    monkeypatch.setattr(mission, "configuration", spy)
    rig = sim_rig({"room": {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]]}, "seed": 2, "engine": "fast"}, {})
    res = mission.run_mission(rig.base, rig.arms, rig.audio, MissionConfig(seed=2, max_stops=1))
    assert res["stops"] == 1 and len(seen) == res["measurements"]  # one analysis per arm setting, no averaging
    assert {p for _, p in seen} == {min(_priority() + BACKGROUND_NICE, 19)}
    assert all(name.startswith("analyse") for name, _ in seen)
