"""Pepper's forward kinematics (vectorised) and its body as the paper's 12 keypoints."""

from __future__ import annotations

import numpy as np

from storage_schemas.core.skeleton import SKELETON
from tasks.pepper.urdf import (
    BASE_HIPS,
    ELBOW_YAW_PITCH_OFFSET,
    FOREARM_LINK,
    HEAD_HEIGHT_M,
    JOINT_NAMES,
    LEFT_SHOULDER_OFFSET,
    LEFT_UPPER_ARM_LINK,
    MIRROR_Y,
    PAPER_TO_PEPPER,
    TORSO_TO_BELLY,
    TORSO_TO_NECK,
)

# ---------------------------------------------------------------------------------------------
# Rotations and forward kinematics (vectorised over any leading shape)


def _rot(axis: str, angle: np.ndarray | float) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about a principal axis."""
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    one, zero = np.ones_like(a), np.zeros_like(a)
    if axis == "x":
        rows = [[one, zero, zero], [zero, c, -s], [zero, s, c]]
    elif axis == "y":
        rows = [[c, zero, s], [zero, one, zero], [-s, zero, c]]
    else:
        rows = [[c, -s, zero], [s, c, zero], [zero, zero, one]]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def torso_rotation(hip_roll: np.ndarray | float, hip_pitch: np.ndarray | float,
                   knee_pitch: np.ndarray | float = 0.0) -> np.ndarray:
    """Orientation (..., 3, 3) of the torso in the base frame (URDF chain torso->hip->tibia)."""
    return _rot("y", -np.asarray(knee_pitch)) @ _rot("y", -np.asarray(hip_pitch)) @ \
        _rot("x", -np.asarray(hip_roll))


def _arm_directions(pitch, roll, yaw, elbow_roll, upper_link: np.ndarray):
    """Upper arm and forearm unit directions in the torso frame for one arm (left convention)."""
    shoulder = _rot("y", pitch) @ _rot("z", roll)
    upper = shoulder @ _unit(upper_link)
    elbow = shoulder @ _rot("y", ELBOW_YAW_PITCH_OFFSET) @ _rot("x", yaw) @ _rot("z", elbow_roll)
    return upper, elbow @ _unit(FOREARM_LINK)


def forward_kinematics(angles: np.ndarray) -> np.ndarray:
    """Robot link directions (..., C, 3) in the base frame, CHAINS order, from (..., J) angles."""
    angles = np.asarray(angles, dtype=np.float64)

    def a(name: str) -> np.ndarray:
        return angles[..., JOINT_NAMES.index(name)]

    torso = torso_rotation(a("HipRoll"), a("HipPitch"), a("KneePitch"))
    up = np.array([0.0, 0.0, 1.0])
    head = torso @ _rot("z", a("HeadYaw")) @ _rot("y", a("HeadPitch")) @ up
    left_upper, left_fore = _arm_directions(
        a("LShoulderPitch"), a("LShoulderRoll"), a("LElbowYaw"), a("LElbowRoll"),
        LEFT_UPPER_ARM_LINK)
    right_upper, right_fore = _arm_directions(
        a("RShoulderPitch"), a("RShoulderRoll"), a("RElbowYaw"), a("RElbowRoll"),
        MIRROR_Y @ LEFT_UPPER_ARM_LINK)
    directions = [torso @ up, head] + [
        np.einsum("...ij,...j->...i", torso, v)
        for v in (left_upper, left_fore, right_upper, right_fore)]
    return np.stack(directions, axis=-2)


def angle_between_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (deg) between direction arrays (..., 3); atan2 form, accurate near 0 and 180."""
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    dot = np.sum(a * b, axis=-1)
    return np.degrees(np.arctan2(cross, dot))



def pepper_keypoints(angles: np.ndarray) -> np.ndarray:
    """Pepper's link points for angles (T, J) as the 12 keypoints (T, 12, 3), paper frame.

    Belly = the hip pivot at the origin, chest = the torso frame's origin, neck = the head
    joint; shoulders, elbows and wrists from the URDF offsets and the arm FK. Drawn with the
    avatar renderer, it shows what the robot does (limits and key-frame interpolation included).
    """
    angles = np.asarray(angles, dtype=np.float64)
    n = angles.shape[0]

    def a(name: str) -> np.ndarray:
        return angles[:, JOINT_NAMES.index(name)]

    torso = torso_rotation(a("HipRoll"), a("HipPitch"), a("KneePitch"))  # (T, 3, 3)

    def in_base(v: np.ndarray) -> np.ndarray:  # torso-frame offsets from the torso origin
        return np.einsum("tij,tj->ti", torso, np.broadcast_to(v - TORSO_TO_BELLY, (n, 3)))

    points = {name: np.zeros((n, 3)) for name in SKELETON.names}
    points["chest"] = in_base(np.zeros(3))
    points["neck"] = in_base(TORSO_TO_NECK)
    head = torso @ _rot("z", a("HeadYaw")) @ _rot("y", a("HeadPitch"))
    points["head_top"] = points["neck"] + head[:, :, 2] * HEAD_HEIGHT_M
    for side, mirror in (("left", np.eye(3)), ("right", MIRROR_Y)):
        prefix = side[0].upper()
        shoulder = in_base(mirror @ LEFT_SHOULDER_OFFSET)
        frame = _rot("y", a(f"{prefix}ShoulderPitch")) @ _rot("z", a(f"{prefix}ShoulderRoll"))
        elbow_frame = frame @ _rot("y", ELBOW_YAW_PITCH_OFFSET) @ \
            _rot("x", a(f"{prefix}ElbowYaw")) @ _rot("z", a(f"{prefix}ElbowRoll"))
        elbow = shoulder + np.einsum("tij,j->ti", torso @ frame, mirror @ LEFT_UPPER_ARM_LINK)
        wrist = elbow + np.einsum("tij,j->ti", torso @ elbow_frame, FOREARM_LINK)
        points[f"{side}_shoulder"], points[f"{side}_elbow"] = shoulder, elbow
        points[f"{side}_wrist"] = wrist
    for name, offset in BASE_HIPS.items():
        points[name] = np.broadcast_to(offset, (n, 3))
    base = np.stack([points[name] for name in SKELETON.names], axis=1)  # (T, 12, 3)
    return base @ PAPER_TO_PEPPER  # rows: v_paper = PAPER_TO_PEPPER^T v_base
