"""How roomhear uses the machine: freed measurement buffers reused (docs/performance.md)."""

import subprocess
import sys

import pytest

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
