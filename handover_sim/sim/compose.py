"""The scene's MJCF composed from the files in ``assets/`` with :mod:`dm_control.mjcf` (see
`handover_sim.sim.scene`'s module docstring), and a per-process cache of the composed string."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from dm_control import mjcf

from handover_sim.errors import ModelElementError
from handover_sim.sim.body import WRIST_START, human_pose
from handover_sim.sim.layout import ASSETS_DIR, CUP_OFFSET_IN_WRIST, HOME_Q, ROBOT_BASE_WORLD

__all__ = ["build_model_xml", "cached_model_xml"]


def _hoist_frame(root: ET.Element, frame_name: str) -> None:
    """Replace the identity attachment frame ``frame_name`` under worldbody by its children."""
    wb = root.find("worldbody")
    for i, el in enumerate(list(wb)):
        if el.tag == "body" and el.get("name") == frame_name:
            for attr in ("pos", "quat", "euler", "axisangle", "xyaxes", "zaxis"):
                if attr in el.attrib:
                    raise ModelElementError("attachment frame", frame_name, f"has a pose ({attr}); cannot hoist")
            wb.remove(el)
            for j, child in enumerate(list(el)):
                wb.insert(i + j, child)
            return
    raise ModelElementError("attachment frame", frame_name)


def build_model_xml(*, assets_dir: Path | str | None = None) -> str:
    """Compose the full scene by dm_control.mjcf and return the MJCF string (with the ``home`` key).

    Parameters
    ----------
    assets_dir : path, optional
        Folder with scene.xml, iiwa14.xml, gripper.xml, human.xml, cup.xml (default: ``assets/``).

    Returns
    -------
    str
        Flattened MJCF of the whole scene.
    """
    d = Path(assets_dir) if assets_dir is not None else ASSETS_DIR
    scene = mjcf.from_path(str(d / "scene.xml"))
    arm = mjcf.from_path(str(d / "iiwa14.xml"))
    gripper = mjcf.from_path(str(d / "gripper.xml"))
    human = mjcf.from_path(str(d / "human.xml"))
    cup = mjcf.from_path(str(d / "cup.xml"))

    # the sub-models' own keyframes do not fit the composed state vector; the scene has its own
    for model in (arm, gripper, human, cup):
        for key in list(model.keyframe.key):
            key.remove()
    # the scene file owns the physics options
    arm.option.integrator = None
    arm.option.timestep = None

    arm.find("site", "flange").attach(gripper)
    mount = scene.worldbody.add("site", name="robot_mount", pos=ROBOT_BASE_WORLD.tolist(), group=4)
    mount.attach(arm)

    cup_start = WRIST_START + CUP_OFFSET_IN_WRIST.pos
    cup_frame = scene.attach(cup)
    cup_frame.pos = cup_start.tolist()
    cup_frame.add("freejoint", name="cup_free")

    scene.attach(human)
    wrist_body = human.find("body", "wrist")
    cup_body = cup.find("body", "cup")
    scene.equality.add(
        "weld",
        name="cup_weld",
        body1=wrist_body,
        body2=cup_body,
        relpose=np.r_[CUP_OFFSET_IN_WRIST.pos, 1.0, 0.0, 0.0, 0.0].tolist(),
        solref=[0.004, 1.0],  # stiffest advisable (2 timesteps): the cup lags a moving hand less
        solimp=[0.95, 0.99, 0.001, 0.5, 2.0],
    )

    # home key: arm at HOME_Q, fingers open, cup at the start pose, human at the start pose
    hp = human_pose(WRIST_START)
    scene.keyframe.add(
        "key",
        name="home",
        qpos=np.r_[HOME_Q, 0.0, 0.0, cup_start, 1.0, 0.0, 0.0, 0.0].tolist(),
        ctrl=np.r_[HOME_Q, 0.0].tolist(),
        mpos=np.r_[hp.torso_pos, hp.upper_arm_pos, hp.forearm_pos, hp.wrist].tolist(),
        mquat=np.r_[[1.0, 0, 0, 0], hp.upper_arm_quat, hp.forearm_quat, [1.0, 0, 0, 0]].tolist(),
    )

    root = ET.fromstring(scene.to_xml_string())
    _hoist_frame(root, "human/")  # mocap bodies must be direct children of the world
    return ET.tostring(root, encoding="unicode")


_XML_CACHE: dict = {}


def cached_model_xml(assets_dir) -> str:
    """`build_model_xml` of ``assets_dir``, composed once per process for the same MJCF files
    (their paths, sizes and modification times): composing takes ~0.15 s, and every LOOCV fold
    builds scenes."""
    d = Path(assets_dir) if assets_dir is not None else ASSETS_DIR
    files = ("scene.xml", "iiwa14.xml", "gripper.xml", "human.xml", "cup.xml")
    try:
        key = (str(d.resolve()),) + tuple(
            (st.st_size, st.st_mtime_ns) for st in ((d / f).stat() for f in files))
    except OSError:  # a file is missing: build_model_xml says which
        return build_model_xml(assets_dir=assets_dir)
    xml = _XML_CACHE.get(key)
    if xml is None:
        xml = _XML_CACHE[key] = build_model_xml(assets_dir=assets_dir)
    return xml
