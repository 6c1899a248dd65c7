"""Pepper as the ROS `pepper_description` URDF declares it: joints, limits, links, frames."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class JointLimit:
    """Position limits (rad) and velocity limit (rad/s) of one joint, from the URDF."""

    lower: float
    upper: float
    velocity: float

    def clamp(self, value: float) -> float:
        return min(max(value, self.lower), self.upper)


# ROS pepper_description URDF (the same values as qibullet's pepper.urdf; docs/design.md).
PEPPER_LIMITS: dict[str, JointLimit] = {
    "HeadYaw": JointLimit(-2.08567, 2.08567, 7.33998),
    "HeadPitch": JointLimit(-0.706858, 0.637045, 9.22756),
    "HipRoll": JointLimit(-0.514872, 0.514872, 2.27032),
    "HipPitch": JointLimit(-1.03847, 1.03847, 2.93276),
    "KneePitch": JointLimit(-0.514872, 0.514872, 2.93276),
    "LShoulderPitch": JointLimit(-2.08567, 2.08567, 7.33998),
    "LShoulderRoll": JointLimit(0.00872665, 1.56207, 9.22756),
    "LElbowYaw": JointLimit(-2.08567, 2.08567, 7.33998),
    "LElbowRoll": JointLimit(-1.56207, -0.00872665, 9.22756),
    "LWristYaw": JointLimit(-1.82387, 1.82387, 17.3835),
    "RShoulderPitch": JointLimit(-2.08567, 2.08567, 7.33998),
    "RShoulderRoll": JointLimit(-1.56207, -0.00872665, 9.22756),
    "RElbowYaw": JointLimit(-2.08567, 2.08567, 7.33998),
    "RElbowRoll": JointLimit(0.00872665, 1.56207, 9.22756),
    "RWristYaw": JointLimit(-1.82387, 1.82387, 17.3835),
}
JOINT_NAMES: tuple[str, ...] = tuple(PEPPER_LIMITS)
RETARGETED_JOINTS: tuple[str, ...] = (
    "HeadPitch", "HipRoll", "HipPitch",
    "LShoulderPitch", "LShoulderRoll", "LElbowYaw", "LElbowRoll",
    "RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll",
)
FIXED_JOINTS: tuple[str, ...] = tuple(n for n in JOINT_NAMES if n not in RETARGETED_JOINTS)

# A neutral arms-down pose (our choice): the value an undefined angle holds on the first frame
# and the value of the fixed joints.
NEUTRAL_POSE: dict[str, float] = {
    "HeadYaw": 0.0, "HeadPitch": 0.0, "HipRoll": 0.0, "HipPitch": 0.0, "KneePitch": 0.0,
    "LShoulderPitch": 1.5, "LShoulderRoll": 0.15, "LElbowYaw": -1.2, "LElbowRoll": -0.5,
    "LWristYaw": 0.0,
    "RShoulderPitch": 1.5, "RShoulderRoll": -0.15, "RElbowYaw": 1.2, "RElbowRoll": 0.5,
    "RWristYaw": 0.0,
}

PAPER_TO_PEPPER = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
ELBOW_YAW_PITCH_OFFSET = -0.157079  # rpy of the LElbowYaw/RElbowYaw joint origin (URDF)
LEFT_UPPER_ARM_LINK = np.array([0.1812, 0.015, 0.00013])  # LShoulderRoll -> LElbowYaw origin
FOREARM_LINK = np.array([0.15, 0.0, 0.0])  # LElbowRoll -> LWristYaw origin
MIRROR_Y = np.diag([1.0, -1.0, 1.0])

# The directions we compare, and the keypoint whose (parent -> keypoint) vector requests each.
CHAINS: tuple[str, ...] = (
    "torso", "head", "left_upper_arm", "left_forearm", "right_upper_arm", "right_forearm",
)
CHAIN_KEYPOINT: dict[str, str] = {
    "torso": "chest", "head": "head_top",
    "left_upper_arm": "left_elbow", "left_forearm": "left_wrist",
    "right_upper_arm": "right_elbow", "right_forearm": "right_wrist",
}
ARM_CHAINS = CHAINS[2:]


TORSO_TO_BELLY = np.array([2e-05, 0.0, -0.139])  # HipRoll joint origin (URDF): the hips' pivot
TORSO_TO_NECK = np.array([-0.038, 0.0, 0.1699])  # HeadYaw joint origin
LEFT_SHOULDER_OFFSET = np.array([-0.057, 0.14974, 0.08682])  # LShoulderPitch joint origin
HEAD_HEIGHT_M = 0.2  # neck joint to the top of Pepper's head (approximate, for drawing)
# Pepper has a wheeled base, not legs: "hips" at fixed points on it, below the hip pivot.
BASE_HIPS = {"left_hip": np.array([0.0, 0.1, -0.12]), "right_hip": np.array([0.0, -0.1, -0.12])}
