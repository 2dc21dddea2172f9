"""The rig as a URDF: base, turret, four arms with a microphone at each tip, the loudspeaker at the centre.

Its joints are the ones ``/joint_states`` names (``convert.JOINTS``): the turret turns about the
loudspeaker's vertical axis, and arm k slides out along the turret's x axis turned by k * 90 degrees,
its extension (loudspeaker centre to microphone) between the contracts' limits. ``base_link`` is on the
floor under the loudspeaker; the array's plane is ``mic_height_m`` above it.
"""

from __future__ import annotations

import math
from xml.etree import ElementTree as ET

from roomhear_svc.contracts.messages import EXTENSION_MAX_M, EXTENSION_MIN_M
from roomhear_svc.ros2.convert import JOINTS


def _link(robot: ET.Element, name: str, geometry: tuple[str, dict[str, str]] | None = None) -> None:
    link = ET.SubElement(robot, "link", name=name)
    if geometry is not None:
        visual = ET.SubElement(link, "visual")
        ET.SubElement(ET.SubElement(visual, "geometry"), geometry[0], geometry[1])


def _joint(
    robot: ET.Element, name: str, kind: str, parent: str, child: str, xyz: str, rpy: str = "0 0 0"
) -> ET.Element:
    j = ET.SubElement(robot, "joint", name=name, type=kind)
    ET.SubElement(j, "parent", link=parent)
    ET.SubElement(j, "child", link=child)
    ET.SubElement(j, "origin", xyz=xyz, rpy=rpy)
    return j


def rig_urdf(mic_height_m: float = 0.5, base_radius_m: float = 0.15, name: str = "roomhear") -> str:
    robot = ET.Element("robot", name=name)
    _link(robot, "base_link", ("cylinder", {"radius": f"{base_radius_m:g}", "length": f"{mic_height_m:g}"}))
    _link(robot, "loudspeaker", ("sphere", {"radius": "0.05"}))
    _joint(robot, "loudspeaker_mount", "fixed", "base_link", "loudspeaker", f"0 0 {mic_height_m:g}")
    turret, *arms = JOINTS
    _link(robot, "turret_link")
    j = _joint(robot, turret, "continuous", "loudspeaker", "turret_link", "0 0 0")
    ET.SubElement(j, "axis", xyz="0 0 1")
    for k, arm in enumerate(arms):
        mount = f"{arm}_mount"
        _link(robot, mount)
        _joint(robot, f"{arm}_direction", "fixed", "turret_link", mount, "0 0 0", f"0 0 {k * math.pi / 2:.12g}")
        _link(robot, f"{arm}_link")
        j = _joint(robot, arm, "prismatic", mount, f"{arm}_link", "0 0 0")
        ET.SubElement(j, "axis", xyz="1 0 0")
        ET.SubElement(
            j, "limit", lower=f"{EXTENSION_MIN_M:g}", upper=f"{EXTENSION_MAX_M:g}", effort="10", velocity="0.2"
        )
        _link(robot, f"microphone_{k}", ("sphere", {"radius": "0.01"}))
        _joint(robot, f"microphone_{k}_mount", "fixed", f"{arm}_link", f"microphone_{k}", "0 0 0")
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"
