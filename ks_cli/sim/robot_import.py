"""A user's own arm + hand MJCF in place of the generated robot (`ks_cli.sim.robot`).

`robot_fragment_from_file` reads the file's sections into an `MjcfFragment` and maps this
project's names (``panda_joint1..7``, the hand joints, pads, sites) to the file's through a
name map, returning the `RobotLayout` that `ks_cli.sim.robot_handles.RobotHandles` resolves.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path

from ks_cli.config import HandConfig
from ks_cli.control.kinematics import FINGERS
from ks_cli.errors import KsError
from ks_cli.sim.mjcf import MjcfFragment
from ks_cli.sim.robot import ARM_ACTUATORS, ARM_JOINTS, RobotLayout

#: Keys of the joint/name map accepted by `robot_fragment_from_file`.
MAP_KEYS = ARM_JOINTS + ARM_ACTUATORS + tuple(f"{f}_pad" for f in FINGERS) + ("tcp", "palm", "flange", "palm_body",
                                                                             "base_body")


def robot_fragment_from_file(path: str | Path, joint_map: Mapping[str, str], hand: HandConfig) -> tuple[MjcfFragment, RobotLayout]:
    """Use the user's own arm + hand MJCF with a name map instead of the generated robot.

    Parameters
    ----------
    path : an MJCF file whose ``<worldbody>`` holds the robot (asset ``file=`` paths are resolved
        against the file's folder and its ``<compiler meshdir/texturedir/assetdir>``); it must
        declare ``<compiler angle="radian"/>``. Its ``<option>`` is ignored (the world's applies).
    joint_map : maps this project's names to the file's names: ``panda_joint1..7``,
        ``panda_actuator1..7``, each ``hand.joints`` name (the hand actuator) and
        ``<joint>_joint`` (the joint it drives), ``thumb_pad`` .. ``little_pad`` (pad geoms;
        sites of the same name are expected), ``tcp``, ``palm``, ``flange`` (sites),
        ``palm_body``, ``base_body``. A missing key keeps this project's name.
    hand : the hand description (joint order).

    Returns
    -------
    (fragment, layout) : the file's sections as an `MjcfFragment` and the names to drive it.
        Distal couplings are whatever the file's own ``<equality>`` holds.
    """
    path = Path(path)
    if not path.is_file():
        raise KsError("no such MJCF file", path)
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise KsError(f"not valid MJCF XML ({exc})", path) from None
    if root.tag != "mujoco":
        raise KsError("not an MJCF file (root element is not <mujoco>)", path)
    unknown = sorted(set(joint_map) - set(MAP_KEYS) - set(hand.joints) - {f"{j}_joint" for j in hand.joints})
    if unknown:
        raise KsError(f"joint map has unknown keys {unknown}", path)
    comp = root.find("compiler")
    if comp is None or comp.get("angle", "degree") != "radian":
        raise KsError('MJCF angles must be in radians: add <compiler angle="radian"/> (the assembled world uses '
                      "radians; MJCF's default is degrees)", path)
    dirs = {"mesh": "", "hfield": "", "texture": "", "skin": ""}
    if comp is not None:
        base = comp.get("assetdir", "")
        dirs = {k: comp.get("meshdir" if k in ("mesh", "skin", "hfield") else "texturedir", base) for k in dirs}
        if comp.get("meshdir") is None:
            dirs["mesh"] = dirs["skin"] = dirs["hfield"] = base
    for tag, sub in dirs.items():
        for el in root.iter(tag):
            if el.get("file"):
                el.set("file", str((path.parent / sub / el.get("file")).resolve()))
    frag = {}
    for section in ("asset", "default", "worldbody", "actuator", "sensor", "contact", "equality", "tendon"):
        el = root.find(section)
        frag[section] = "" if el is None else "\n".join(ET.tostring(c, encoding="unicode") for c in el)
    if not frag["worldbody"].strip():
        raise KsError("MJCF file has an empty <worldbody>", path)
    m = dict(joint_map)
    layout = RobotLayout(
        prefix="",
        arm_joints=tuple(m.get(j, j) for j in ARM_JOINTS),
        arm_actuators=tuple(m.get(a, a) for a in ARM_ACTUATORS),
        hand_actuators=tuple(m.get(j, j) for j in hand.joints),
        hand_joints=tuple(m.get(f"{j}_joint", f"{j}_joint") for j in hand.joints),
        coupled=(),
        pad_geoms=tuple(m.get(f"{f}_pad", f"{f}_pad") for f in FINGERS),
        pad_sites=tuple(m.get(f"{f}_pad", f"{f}_pad") for f in FINGERS),
        tcp_site=m.get("tcp", "tcp"),
        palm_site=m.get("palm", "palm"),
        flange_site=m.get("flange", "flange"),
        palm_body=m.get("palm_body", "palm"),
        base_body=m.get("base_body", "panda_link0"),
    )
    return MjcfFragment(**frag), layout
