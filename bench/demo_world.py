"""The demo's world and audio, shared by the benchmarks that time a mission (the README quotes them)."""

from __future__ import annotations

from typing import Any


def demo_world(seed: int) -> dict[str, Any]:
    """6 x 5 m, start (2.0, 1.5), heading 20 degrees: the mission of `make demo`."""
    return {
        "room": {"corners": [[0, 0], [6, 0], [6, 5], [0, 5]]},
        "start": [2.0, 1.5],
        "heading_deg": 20.0,
        "seed": seed,
        "engine": "fast",
    }


def demo_audio(fidelity: str) -> dict[str, Any]:
    return {"fidelity": fidelity, "snr_db": 40.0}
