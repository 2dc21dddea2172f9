"""A mission's observations as versioned JSON, for the map database's journal.

A resumed mission replays its observations into a new planner, which must come out as the one
that stopped: so every value comes back exactly (arrays as their raw bytes with dtype and shape,
numpy scalars as themselves). And the database outlives the code that wrote it: so reading a row
builds only the observation types named here, from fields they declare, and numeric arrays; a
row that is anything else (a pickle of an older version, another schema) is refused with the
reason, never executed.
"""

from __future__ import annotations

import base64
import dataclasses
import json
from functools import cache
from typing import Any

import numpy as np

SCHEMA = "roomhear.observation/1"
_NUMERIC = "biuf"  # the dtype kinds an array may have: bool, int, uint, float


class UnreadableObservation(ValueError):
    """A journal row this version does not read (older format, other schema, or damaged)."""


@cache
def _types() -> dict[str, type]:
    from roomhear_svc.estimation.clusters import Cluster
    from roomhear_svc.estimation.images import Candidates
    from roomhear_svc.estimation.stop import ConfigCandidates, StopAnalysis, Vertical
    from roomhear_svc.planning.base import MoveResult, ScanResult

    kinds = (ScanResult, MoveResult, StopAnalysis, ConfigCandidates, Candidates, Cluster, Vertical)
    return {t.__name__: t for t in kinds}


def _enc(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        if v.dtype.kind not in _NUMERIC:
            raise TypeError(f"journal: arrays of {v.dtype} are not kept")
        return {"$nd": v.dtype.str, "shape": list(v.shape), "b64": base64.b64encode(v.tobytes()).decode()}
    if isinstance(v, np.generic):
        return {"$np": v.dtype.str, "v": v.item()}
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        name = type(v).__name__
        if _types().get(name) is not type(v):
            raise TypeError(f"journal: {name} is not an observation type")
        return {"$type": name, **{f.name: _enc(getattr(v, f.name)) for f in dataclasses.fields(v)}}
    if isinstance(v, dict):
        if any(not isinstance(k, str) or k.startswith("$") for k in v):
            raise TypeError("journal: dict keys must be strings not starting with '$'")
        return {k: _enc(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_enc(x) for x in v]
    if v is None or isinstance(v, bool | int | float | str):
        return v
    raise TypeError(f"journal: {type(v).__name__} is not kept")


def _dec(v: Any) -> Any:
    if isinstance(v, list):
        return [_dec(x) for x in v]
    if not isinstance(v, dict):
        return v
    if "$nd" in v:
        dt = np.dtype(v["$nd"])
        if dt.kind not in _NUMERIC:
            raise UnreadableObservation(f"an array of dtype {dt}")
        return np.frombuffer(base64.b64decode(v["b64"]), dtype=dt).reshape(v["shape"]).copy()
    if "$np" in v:
        dt = np.dtype(v["$np"])
        if dt.kind not in _NUMERIC:
            raise UnreadableObservation(f"a scalar of dtype {dt}")
        return dt.type(v["v"])
    if "$type" in v:
        cls = _types().get(v["$type"])
        if cls is None:
            raise UnreadableObservation(f"type {v['$type']!r} is not an observation type")
        args = {k: x for k, x in v.items() if k != "$type"}
        names = {f.name for f in dataclasses.fields(cls)}
        if not set(args) <= names:
            raise UnreadableObservation(f"{cls.__name__} has no field(s) {sorted(set(args) - names)}")
        return cls(**{k: _dec(x) for k, x in args.items()})
    return {k: _dec(x) for k, x in v.items()}


def dumps(observation: Any) -> bytes:
    return json.dumps({"schema": SCHEMA, "observation": _enc(observation)}, separators=(",", ":")).encode()


def loads(data: bytes) -> Any:
    """The observation a row holds; ``UnreadableObservation`` saying why if this version cannot read it."""
    try:
        doc = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise UnreadableObservation(f"not {SCHEMA} JSON (an older version's pickle?)") from None
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        got = doc.get("schema") if isinstance(doc, dict) else type(doc).__name__
        raise UnreadableObservation(f"schema {got!r}, this version reads {SCHEMA!r}")
    try:
        return _dec(doc["observation"])
    except UnreadableObservation:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise UnreadableObservation(f"a damaged observation ({type(exc).__name__}: {exc})") from None
