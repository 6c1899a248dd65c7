"""Pepper retargeting (paper VI-A): keypoint vectors -> joint angles -> a NAOqi timeline.

Modules: `urdf` (joints, limits, links), `kinematics` (FK, Pepper's body as keypoints),
`retarget` (IK within limits), `timeline` (key frames, interpolation, the NAOqi timeline),
`client` (playback on a robot).

Frames
------
The paper's frame after rotation (IV-D, eq. 1-2; tasks/gesture/keypoints.py) has z up and x
towards the
person's LEFT shoulder; the person then faces -y (right-handed: y = z x x = up x left = back).
Pepper's torso and base frames (ROS ``pepper_description`` URDF) have x FORWARD, y LEFT, z UP.
So a direction maps as

    pepper x = -paper y,   pepper y = paper x,   pepper z = paper z      (``PAPER_TO_PEPPER``)

a quarter turn about z (determinant +1): lengths, angles and handedness are preserved.

Kinematics (URDF joint origins/axes; every value below is quoted from it)
-------------------------------------------------------------------------
* base (tibia) -> torso: ``KneePitch``, ``HipPitch`` about y and ``HipRoll`` about x, with the
  torso as the URDF's parent, so the torso's orientation in the base is
  ``Ry(-knee) Ry(-hip_pitch) Rx(-hip_roll)`` (negative HipPitch leans forward);
* torso -> head: ``HeadYaw`` about z, ``HeadPitch`` about y (positive looks down);
* torso -> left arm: ``LShoulderPitch`` about y (positive lowers the arm), ``LShoulderRoll``
  about z, link (0.1812, 0.015, 0.00013) m to the elbow, whose frame is pitched -0.157079 rad
  (rpy 0 -0.157079 0), ``LElbowYaw`` about x, ``LElbowRoll`` about z, link (0.15, 0, 0) m to
  the wrist. The right arm is the left arm mirrored in the xz plane: same pitch, negated
  roll/yaw angles and limits.

The requested directions are the paper's vectors (IV-E vector normalisation): belly->chest
drives the hips, neck->head_top the head, shoulder->elbow and elbow->wrist each arm; the robot's
directions are its link vectors in the same base frame. A single neck->head_top direction says
nothing about the head's turn about itself, so HeadYaw stays fixed, as do KneePitch and the
wrists.
"""

from tasks.pepper.client import NaoqiRobot, Robot, RobotError
from tasks.pepper.kinematics import (
    angle_between_deg,
    forward_kinematics,
    pepper_keypoints,
    torso_rotation,
)
from tasks.pepper.retarget import (
    RetargetConfig,
    RetargetResult,
    requested_directions,
    retarget,
)
from tasks.pepper.timeline import (
    INTERPOLATIONS,
    KeyRateError,
    Timeline,
    TimelineConfig,
    build_timeline,
    interpolate_angles,
    key_frame_indices,
    key_rate_error,
    timeline_angles,
    timeline_problems,
    validate_timeline,
)
from tasks.pepper.urdf import (
    ARM_CHAINS,
    CHAIN_KEYPOINT,
    CHAINS,
    ELBOW_YAW_PITCH_OFFSET,
    FIXED_JOINTS,
    JOINT_NAMES,
    NEUTRAL_POSE,
    PAPER_TO_PEPPER,
    PEPPER_LIMITS,
    RETARGETED_JOINTS,
    JointLimit,
)

__all__ = [
    "ARM_CHAINS", "CHAINS", "CHAIN_KEYPOINT", "ELBOW_YAW_PITCH_OFFSET", "FIXED_JOINTS",
    "INTERPOLATIONS", "JOINT_NAMES", "NEUTRAL_POSE", "PAPER_TO_PEPPER", "PEPPER_LIMITS",
    "RETARGETED_JOINTS", "JointLimit", "KeyRateError", "NaoqiRobot", "RetargetConfig",
    "RetargetResult", "Robot", "RobotError", "Timeline", "TimelineConfig", "angle_between_deg",
    "build_timeline", "forward_kinematics", "interpolate_angles", "key_frame_indices",
    "key_rate_error", "pepper_keypoints", "requested_directions", "retarget", "timeline_angles",
    "timeline_problems", "torso_rotation", "validate_timeline",
]
