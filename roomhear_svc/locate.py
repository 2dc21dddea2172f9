"""``roomhear locate``: the walls one stop can hear, from RIRs recorded by anyone.

Input (npz): ``rirs`` (configurations x 4 x samples), ``mics`` (configurations x 4 x 2,
metres, source at the origin), ``fs`` (Hz), optionally ``c`` (m/s, default 343) and
``t0`` (seconds of sample 0 after the emission, default 0). Output
``roomhear.locate/1``: image sources and wall lines in the source-centred frame,
ordered by support.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from roomhear_svc.estimation.stop import StopParams, analyse, configuration, first_order_candidates

SCHEMA = "roomhear.locate/1"


class LocateInputError(ValueError):
    pass


def load_npz(path: str | Path) -> dict[str, Any]:
    """Read and check a locate input file; errors name the field and what it must be."""
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise LocateInputError(f"--rirs: cannot read {path} as npz ({exc})") from exc
    for key in ("rirs", "mics", "fs"):
        if key not in data:
            raise LocateInputError(f"{key}: missing from {path} (needs rirs, mics, fs; optional c, t0)")
    rirs = np.asarray(data["rirs"], dtype=float)
    mics = np.asarray(data["mics"], dtype=float)
    if rirs.ndim != 3 or rirs.shape[1] != 4 or rirs.shape[2] < 16:
        raise LocateInputError(f"rirs: must be configurations x 4 x samples, got shape {rirs.shape}")
    if mics.shape != (rirs.shape[0], 4, 2):
        raise LocateInputError(f"mics: must be {rirs.shape[0]} x 4 x 2 (metres, source at origin), got {mics.shape}")
    out: dict[str, Any] = {"rirs": rirs, "mics": mics}
    for key, default, lo, hi in (("fs", None, 1_000.0, 1e6), ("c", 343.0, 200.0, 450.0), ("t0", 0.0, -1.0, 1.0)):
        val = data.get(key, default)
        try:
            x = float(np.asarray(val).reshape(()))
        except (TypeError, ValueError) as exc:
            raise LocateInputError(f"{key}: must be a single number") from exc
        if not (math.isfinite(x) and lo <= x <= hi):
            raise LocateInputError(f"{key}: must be in [{lo}, {hi}], got {x}")
        out[key] = x
    if not np.all(np.isfinite(rirs)) or not np.all(np.isfinite(mics)):
        raise LocateInputError("rirs: every sample and microphone coordinate must be finite")
    return out


def locate(
    rirs: np.ndarray, mics: np.ndarray, fs: float, c: float = 343.0, t0: float = 0.0, params: StopParams | None = None
) -> dict[str, Any]:
    # recorded (3D) RIRs hold floor and ceiling echoes between the wall echoes: pick more peaks
    prm = replace(params or StopParams(max_peaks=60), c_m_s=c)
    prm = replace(prm, min_support=min(prm.min_support, rirs.shape[0]))
    configs = [configuration(rirs[k], mics[k], fs, prm, t0) for k in range(rirs.shape[0])]
    stop = analyse(configs, prm)
    walls = first_order_candidates(stop, prm)
    first = {id(cl) for cl, _ in walls}
    images = [
        {
            "position": cl.position.tolist(),
            "distance_m": cl.distance_m,
            "support": cl.support,
            "spread_m": cl.spread_m,
            "first_order": id(cl) in first,
        }
        for cl in stop.strong(prm)
    ]
    images.sort(key=lambda d: (-d["support"], d["distance_m"]))
    wall_list = sorted(
        ({**w.to_dict(), "image": cl.position.tolist()} for cl, w in walls),
        key=lambda d: (-d["support"], d["offset_m"]),
    )
    return {
        "schema": SCHEMA,
        "configurations": int(rirs.shape[0]),
        "fs_hz": fs,
        "c_m_s": c,
        "image_sources": images,
        "walls": wall_list,
    }
