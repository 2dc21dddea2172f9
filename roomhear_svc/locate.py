"""``roomhear locate``: the walls one stop can hear, from RIRs recorded by anyone.

Two inputs (npz; docs/locate.md):

- the robot's layout: ``rirs`` (configurations x 4 x samples), ``mics``
  (configurations x 4 x 2, metres, in the source's horizontal plane, source at the
  origin). Walls, and the floor and the ceiling from the echoes' |z| (3D analysis).
- any geometry: ``mics`` [M, 3] or [configurations, M, 3] (M >= 4) and ``source``
  [3] in a frame of the user's choice (z up), ``rirs`` [M, samples] or
  [configurations, M, samples]. Reflecting planes (``estimation.planes``), and the
  source as the direct paths place it.

Both take ``fs`` (Hz), optionally ``c`` (m/s, default 343) and ``t0`` (seconds of
sample 0 after the emission, default 0). Output ``roomhear.locate/2``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from roomhear_svc.estimation import transducer
from roomhear_svc.estimation.planes import GeometryError, check_geometry, locate_planes
from roomhear_svc.estimation.stop import StopParams, analyse, configuration, first_order_candidates

SCHEMA = "roomhear.locate/2"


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
    out: dict[str, Any] = {}
    if mics.shape[-1] == 3 or "source" in data:
        rirs, mics, source = _general(rirs, mics, data.get("source"))
        out["source"] = source
    else:
        if rirs.ndim != 3 or rirs.shape[1] != 4 or rirs.shape[2] < 16:
            raise LocateInputError(f"rirs: must be configurations x 4 x samples, got shape {rirs.shape}")
        if mics.shape != (rirs.shape[0], 4, 2):
            raise LocateInputError(
                f"mics: must be {rirs.shape[0]} x 4 x 2 (metres, source at origin), got {mics.shape}"
            )
    out |= {"rirs": rirs, "mics": mics}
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


def _general(
    rirs: np.ndarray, mics: np.ndarray, source: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Any geometry: configurations flattened into one array of channels (they share the source)."""
    if source is None:
        raise LocateInputError("source: missing; with mics of shape [M, 3] the source's [x, y, z] is needed")
    src = np.asarray(source, dtype=float)
    if src.shape != (3,) or not np.all(np.isfinite(src)):
        raise LocateInputError(f"source: must be [x, y, z] in metres, got shape {src.shape}")
    if mics.ndim not in (2, 3) or mics.shape[-1] != 3:
        raise LocateInputError(f"mics: must be M x 3 or configurations x M x 3, got {mics.shape}")
    want = mics.shape[:-1]
    if rirs.shape[:-1] != want or rirs.shape[-1] < 64:
        raise LocateInputError(
            f"rirs: must be {' x '.join(map(str, want))} x samples to match mics {mics.shape}, got {rirs.shape}"
        )
    m, r = mics.reshape(-1, 3), rirs.reshape(-1, rirs.shape[-1])
    try:
        check_geometry(m, src)
    except GeometryError as exc:
        raise LocateInputError(str(exc)) from exc
    return r, m, src


def locate(
    rirs: np.ndarray,
    mics: np.ndarray,
    fs: float,
    c: float = 343.0,
    t0: float = 0.0,
    params: StopParams | None = None,
    source: np.ndarray | None = None,
) -> dict[str, Any]:
    if source is not None:
        return locate_general(rirs, mics, np.asarray(source, dtype=float), fs, c, t0)
    # recorded (3D) RIRs hold floor and ceiling echoes between the wall echoes: pick more peaks,
    # and analyse in (x, y, |z|): a planar array hears the floor and the ceiling over the source
    prm = replace(params or StopParams(max_peaks=60, space="3d"), c_m_s=c)
    prm = replace(prm, min_support=min(prm.min_support, rirs.shape[0]))
    # the loudspeaker and microphones' response, learnt from every direct path of the stop, divided out
    expect = np.linalg.norm(mics, axis=-1).reshape(-1) / c - t0
    tr = transducer.learn(rirs.reshape(-1, rirs.shape[-1]), expect, fs)
    if tr is not None and tr.needed:
        rirs, t0 = tr.equalise(rirs), t0 + tr.offset_s
        prm = replace(prm, sidelobes=tr.sidelobes())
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
    v = stop.vertical
    return {
        "schema": SCHEMA,
        "configurations": int(rirs.shape[0]),
        "fs_hz": fs,
        "c_m_s": c,
        "image_sources": images,
        "walls": wall_list,
        "floor_m": v.floor_m if v else None,
        "ceiling_m": v.ceiling_m if v and not v.ambiguous else None,
        "height_m": v.height_m if v and not v.ambiguous else None,
        "transducer": transducer_report(tr),
    }


def transducer_report(tr: transducer.Transducer | None) -> dict[str, Any] | None:
    """What was learnt of the loudspeaker and microphones (None: no direct path to learn from)."""
    if tr is None:
        return None
    return {
        "channels": tr.channels,
        "coherence": tr.coherence,
        "compactness": tr.compactness,
        "equalised": tr.needed,
        "offset_s": tr.offset_s if tr.needed else 0.0,
        "pulse_ms": tr.pulse.size / tr.fs_hz * 1e3,
    }


def locate_general(
    rirs: np.ndarray, mics: np.ndarray, source: np.ndarray, fs: float, c: float = 343.0, t0: float = 0.0
) -> dict[str, Any]:
    """Any geometry: the reflecting planes and the source's fit, in the input's frame (z up)."""
    src, planes, scored = locate_planes(rirs, mics, source, fs, c, t0)
    # where chance explains everything, hundreds of candidates: the best-supported ones are reported
    unresolved = sorted((p for p in planes if not p.resolved), key=lambda p: (-p.support, p.spread_m))
    kept = {id(p) for p in unresolved[:MAX_UNRESOLVED]}
    shown = [p for p in planes if p.resolved or id(p) in kept]
    return {
        "schema": SCHEMA,
        "channels": int(mics.shape[0]),
        "fs_hz": fs,
        "c_m_s": c,
        "source_fit": {
            "position": src.position.tolist(),
            "given": source.tolist(),
            "residual_m": src.residual_m,
            "channels_used": int(src.used.sum()),
        },
        "planes": [p.to_dict() for p in shown],
        "unresolved_left_off": len(planes) - len(shown),
        "gravity": [g.to_dict() for g in scored],
        "caveat": CAVEAT,
    }


MAX_UNRESOLVED = 24  # unresolved planes reported, most channels first (the rest counted)
CAVEAT = (
    "resolved planes are verified on simulated RIRs (every surface within 1 cm, nothing else resolved); on "
    "measured RIRs (dEchorate, bench/real_rirs.py) the gravity prior's floor and ceiling are (the ceiling "
    "within 1 cm, the floor under absorbing panels within 5 cm) and no wall is: unresolved planes are "
    "candidates, not findings"
)
