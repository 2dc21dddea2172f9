"""The planner's side of the wire: the map, the mission result, the progress and the replies.

One pydantic model each, as the drivers' messages are: the planner service
builds them, a client parses them, ``docs/protocol.md``'s tables and
``docs/schema/*.json`` (JSON Schema, for a client in any language) are
generated from them (``python -m roomhear_svc.contracts.planner --write``),
and a test checks the generated files are the ones in the repo. Every pose and
point is in the robot's start frame, metres and radians.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from roomhear_svc.contracts.status import MissionStatus

MAP_SCHEMA = "roomhear.map/2"
MISSION_SCHEMA = "roomhear.mission/2"


class Wire(BaseModel):
    model_config = ConfigDict(extra="forbid")


class WallLine(Wire):
    point: list[float] = Field(description="a point of the wall's line (m)")
    normal: list[float] = Field(description="unit normal, pointing away from the start")
    offset_m: float = Field(description="the line's distance from the start (m)")
    spread_m: float = Field(description="scatter of the image sources behind it (m)")
    support: int = Field(description="image sources behind it")


class Confirmation(WallLine):
    stop: int = Field(description="the stop (index) that heard the wall")


class MapWall(WallLine):
    confirmations: list[Confirmation] = Field(description="the wall as each stop that confirmed it heard it")


class MapSnapshot(Wire):
    """``roomhear/<robot>/map``: the map as it stands; persisted, the same after a restart."""

    schema_: str = Field(MAP_SCHEMA, alias="schema", description=f"`{MAP_SCHEMA}` (`/1` had no `height_m`)")
    mission_id: str | None = Field(None, description="null before any mission")
    status: MissionStatus | Literal["idle"] = Field(description="`idle` before any mission")
    height_m: float | None = Field(None, description="floor to ceiling (3D); null in the flat world")
    stops: int = Field(description="stops made so far")
    measurements: int = Field(description="sweeps measured so far")
    rig_time_s: float = Field(0.0, description="the rig's time so far (s, the rig-time model's)")
    walls: list[MapWall] = Field(description="the walls confirmed so far")
    corners: list[list[float]] = Field(description="the room polygon's corners, once closed")
    dimensions: list[float] = Field(description="the polygon's side lengths (m)")
    trajectory: list[list[float]] = Field(description="[x, y, heading] of every pose the robot took")
    stop_poses: list[list[float]] = Field([], description="[x, y, heading] of every stop")
    images: list[list[float]] = Field([], description="the image sources heard so far, [x, y] (m)")
    error: str | None = Field(None, description="why a failed or abandoned mission ended")
    paused_reason: str | None = Field(None, description="while paused: a driver lost, an emergency stop")

    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    def wire(self) -> bytes:
        return self.model_dump_json(by_alias=True, exclude_none=False).encode()

    def stored(self) -> dict[str, Any]:
        return self.model_dump(mode="json", by_alias=True)


class Cluster(Wire):
    """An image source one stop heard (a cluster of candidates)."""

    stop: int = Field(description="the stop (index)")
    position: list[float] = Field(description="where (m)")
    support: int = Field(description="candidates behind it")


class Reflector(WallLine):
    heard_m: list[list[float]] | None = Field(
        None,
        description="the stretch of it echoes reflected on, two [x, y] ends (m, start frame): the surface, "
        "as far as they show it",
    )


class MissionResult(Wire):
    """``planner/result``'s ``result`` and ``roomhear mission --out``: how a mission ended (docs/mission.md)."""

    schema_: str = Field(MISSION_SCHEMA, alias="schema", description=f"`{MISSION_SCHEMA}`")
    success: bool = Field(description="true only when the evidence supports the polygon")
    reason: str = Field(description="why it ended: closed, or what is unresolved")
    verified: bool = Field(
        False,
        description="a success under closure walls: every corner shown reached by both its walls and every wall "
        "heard along its edge; a success under evidence (the fast mode for rooms known to be convex) or paper "
        "is not (a side room off a wall's middle no stop heard through may be missing)",
    )
    planner: str = Field(description="the planner's name")
    seed: int = Field(description="the mission's seed")
    unshown_corners: list[list[float]] = Field(
        default_factory=list,
        description="corners of the polygon no echo shows both walls reaching, [x, y] m (start frame); empty on "
        "a verified success",
    )
    unheard_stretches: list[list[float]] = Field(
        default_factory=list,
        description="stretches of the polygon's walls over 1 m no echo was heard reflecting from, "
        "[x0, y0, x1, y1] m (start frame): where an opening may be; empty on a verified success",
    )
    stops: int = Field(description="stops made")
    verification_stops: int = Field(
        0,
        description="of the stops, those made after the walls closed a polygon, for the evidence the closure "
        "rule asks (corners to show, stretches to hear)",
    )
    measurements: int = Field(description="sweeps measured")
    path_length_m: float = Field(description="distance the base travelled (m)")
    contacts: int = Field(description="moves that ended against something")
    rig_time_s: float = Field(
        description="modelled time on a real rig: sweeps, arm and base motion, repeated sweeps included"
    )
    repeated_sweeps: int = Field(
        0, description="sweeps played again after a restart of the planner (not in measurements; in rig_time_s)"
    )
    compute_time_s: float = Field(description="CPU time of the mission's process (s)")
    corners: list[list[float]] = Field(description="the room polygon's corners (m); empty if not closed")
    dimensions: list[float] = Field(description="the polygon's side lengths (m)")
    area_m2: float | None = Field(description="the polygon's area; null if not closed")
    height_m: float | None = Field(None, description="floor to ceiling (3D); null in the flat world")
    mic_height_m: float | None = Field(None, description="the array's height above the floor, as heard")
    height_spread_m: float | None = Field(None, description="scatter of the floor and ceiling candidates (m)")
    walls: list[MapWall] = Field(description="the walls confirmed")
    reflectors: list[Reflector] = Field(
        default_factory=list,
        description="surfaces heard inside the room, not its walls: a shelf's face, a sofa's back (a wall was "
        "heard behind each, parallel; docs/mission.md)",
    )
    trajectory: list[list[float]] = Field(description="[x, y, heading] of every pose the robot took")
    stop_poses: list[list[float]] = Field(description="[x, y, heading] of every stop")
    clusters: list[Cluster] = Field(description="the image sources every stop heard")
    config: dict[str, Any] = Field(description="the MissionConfig it ran with")
    c_m_s: float | None = Field(None, description="the speed of sound the mission used (fitted, or given)")
    mission_id: str | None = Field(None, description="over the services: the mission's id")
    truth: dict[str, Any] | None = Field(None, description="simulation only: the true room, for reports")
    errors: dict[str, Any] | None = Field(None, description="simulation only: the map against the truth")

    model_config = ConfigDict(extra="forbid", populate_by_name=True)


class StartReply(Wire):
    """``planner/start``'s reply."""

    mission_id: str = Field(description="the new mission's id")


class ResultReply(Wire):
    """``planner/result``'s reply."""

    mission_id: str = Field(description="the mission asked for (default: the last)")
    status: MissionStatus = Field(description="where the mission is")
    result: MissionResult | None = Field(description="null until the mission has ended and its result is stored")


class Progress(Wire):
    """``planner/progress`` (publication): after every stop and move, on pause and resume, and at the end."""

    mission_id: str | None = Field(description="the mission")
    status: MissionStatus | Literal["idle"] = Field(description="where it is")
    stops: int = Field(description="stops made so far")
    measurements: int = Field(description="sweeps measured so far")
    walls: int = Field(description="walls confirmed so far")
    rig_time_s: float = Field(0.0, description="the rig's time so far (s, the rig-time model's)")
    paused_reason: str | None = Field(None, description="while paused: why")


MODELS: dict[str, type[BaseModel]] = {
    "map": MapSnapshot,
    "mission": MissionResult,
    "progress": Progress,
    "start-reply": StartReply,
    "result-reply": ResultReply,
}


def schemas() -> dict[str, str]:
    """file name -> JSON Schema text, as kept in ``docs/schema/``."""
    return {
        f"{name}.json": json.dumps(m.model_json_schema(by_alias=True), indent=2) + "\n" for name, m in MODELS.items()
    }


def _type_of(prop: dict[str, Any], defs: dict[str, Any]) -> str:
    if "$ref" in prop:
        name = prop["$ref"].rsplit("/", 1)[-1]
        return _type_of(defs[name], defs) if "enum" in defs.get(name, {}) else f"`{name}`"
    if "anyOf" in prop:
        return " or ".join(_type_of(p, defs) for p in prop["anyOf"])
    if "enum" in prop:
        return " / ".join(f"`{v}`" for v in prop["enum"])
    if "const" in prop:
        return f"`{prop['const']}`"
    if prop.get("type") == "array":
        return f"[{_type_of(prop.get('items', {}), defs)}]"
    return str(prop.get("type", "any"))


def field_tables() -> str:
    """The Markdown tables of docs/protocol.md's "Planner wire" section, one per model."""
    out = []
    seen: set[str] = set()
    every: list[type[BaseModel]] = [*MODELS.values(), MapWall, Confirmation, Cluster]
    for m in every:
        if m.__name__ in seen:
            continue
        seen.add(m.__name__)
        sch = m.model_json_schema(by_alias=True)
        req = set(sch.get("required", []))
        doc = (m.__doc__ or "").strip().splitlines()
        out.append(f"`{m.__name__}`" + (f": {doc[0]}" if doc else ""))
        out.append("")
        out.append("| field | type | required | meaning |")
        out.append("| --- | --- | --- | --- |")
        for name, prop in sch["properties"].items():
            out.append(
                f"| `{name}` | {_type_of(prop, sch.get('$defs', {}))} | {'yes' if name in req else 'no'} "
                f"| {prop.get('description', '')} |"
            )
        out.append("")
    return "\n".join(out)


BEGIN, END = "<!-- planner-wire: generated by python -m roomhear_svc.contracts.planner --write docs -->", "<!-- end -->"


def with_tables(protocol_md: str) -> str:
    """docs/protocol.md with its generated block replaced by the tables of the models as they are."""
    head, rest = protocol_md.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{field_tables()}{END}{tail}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m roomhear_svc.contracts.planner")
    ap.add_argument("--write", type=Path, metavar="DOCS", help="write DOCS/schema/*.json and DOCS/protocol.md's tables")
    args = ap.parse_args(argv)
    if not args.write:
        print(field_tables())
        return 0
    (args.write / "schema").mkdir(parents=True, exist_ok=True)
    for name, text in schemas().items():
        (args.write / "schema" / name).write_text(text)
    proto = args.write / "protocol.md"
    proto.write_text(with_tables(proto.read_text()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
