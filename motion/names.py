"""Joint name sets for written motion: SMPL (ours), Mixamo and Unity ``HumanBodyBones``.

Each set names the 22 canonical joints (SMPL order, ``skeleton.JOINT_NAMES``) the way a rig
expects. SMPL names a *joint* by the bone that starts there differently from most rigs, so the
mapping shifts by one bone along the arms and feet:

* SMPL ``left_collar`` is the clavicle (Mixamo ``LeftShoulder``, Unity ``LeftShoulder``);
* SMPL ``left_shoulder`` is the upper arm (Mixamo ``LeftArm``, Unity ``LeftUpperArm``);
* SMPL ``left_elbow`` / ``left_wrist`` are the forearm and hand (``LeftForeArm`` / ``LeftLowerArm``,
  ``LeftHand``);
* SMPL ``left_hip`` / ``left_knee`` are the thigh and shin (``LeftUpLeg`` / ``LeftUpperLeg``,
  ``LeftLeg`` / ``LeftLowerLeg``);
* SMPL ``left_ankle`` is the foot (``LeftFoot``) and SMPL ``left_foot`` the toes
  (``LeftToeBase``, ``LeftToes``);
* SMPL ``spine1``, ``spine2``, ``spine3`` are Mixamo ``Spine``, ``Spine1``, ``Spine2`` and Unity
  ``Spine``, ``Chest``, ``UpperChest``.

"Left" is the body's left (+X in MorphoStyle's frame) in every set. Mixamo names carry the
``mixamorig:`` namespace Mixamo's own files use (the ``mixamo`` rig map reads them with or without
it).
"""

from __future__ import annotations

from morphostyle.errors import ConfigError
from morphostyle.motion.skeleton import JOINT_NAMES

# Canonical (SMPL) joint -> Mixamo bone, without the namespace prefix.
_MIXAMO: dict[str, str] = {
    "pelvis": "Hips", "left_hip": "LeftUpLeg", "right_hip": "RightUpLeg", "spine1": "Spine",
    "left_knee": "LeftLeg", "right_knee": "RightLeg", "spine2": "Spine1", "left_ankle": "LeftFoot",
    "right_ankle": "RightFoot", "spine3": "Spine2", "left_foot": "LeftToeBase", "right_foot": "RightToeBase",
    "neck": "Neck", "left_collar": "LeftShoulder", "right_collar": "RightShoulder", "head": "Head",
    "left_shoulder": "LeftArm", "right_shoulder": "RightArm", "left_elbow": "LeftForeArm",
    "right_elbow": "RightForeArm", "left_wrist": "LeftHand", "right_wrist": "RightHand",
}

#: Namespace prefix of Mixamo bone names.
MIXAMO_PREFIX = "mixamorig:"

# Canonical (SMPL) joint -> Unity HumanBodyBones.
_UNITY: dict[str, str] = {
    "pelvis": "Hips", "left_hip": "LeftUpperLeg", "right_hip": "RightUpperLeg", "spine1": "Spine",
    "left_knee": "LeftLowerLeg", "right_knee": "RightLowerLeg", "spine2": "Chest", "left_ankle": "LeftFoot",
    "right_ankle": "RightFoot", "spine3": "UpperChest", "left_foot": "LeftToes", "right_foot": "RightToes",
    "neck": "Neck", "left_collar": "LeftShoulder", "right_collar": "RightShoulder", "head": "Head",
    "left_shoulder": "LeftUpperArm", "right_shoulder": "RightUpperArm", "left_elbow": "LeftLowerArm",
    "right_elbow": "RightLowerArm", "left_wrist": "LeftHand", "right_wrist": "RightHand",
}

#: Name set -> the 22 joint names in canonical (SMPL) order.
NAME_SETS: dict[str, tuple[str, ...]] = {
    "smpl": JOINT_NAMES,
    "mixamo": tuple(MIXAMO_PREFIX + _MIXAMO[n] for n in JOINT_NAMES),
    "unity": tuple(_UNITY[n] for n in JOINT_NAMES),
}


def joint_names(name_set: str = "smpl") -> tuple[str, ...]:
    """The 22 joint names of ``name_set`` ("smpl", "mixamo" or "unity") in canonical (SMPL) order."""
    try:
        return NAME_SETS[name_set.lower()]
    except (KeyError, AttributeError):
        raise ConfigError(f"unknown joint name set {name_set!r}", f"use one of {', '.join(NAME_SETS)}") from None


def name_map(name_set: str) -> dict[str, str]:
    """Canonical (SMPL) joint name -> its name in ``name_set``."""
    return dict(zip(JOINT_NAMES, joint_names(name_set), strict=True))
