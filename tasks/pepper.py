"""Pepper retargeting (paper VI-A): keypoint vectors -> joint angles -> a NAOqi timeline.

Frames
------
The paper's frame after rotation (IV-D, eq. 1-2; tasks/keypoints.py) has z up and x towards the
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
wrists (the issue: "WristYaw and KneePitch fixed").
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from storage_schemas.skeleton import FPS, N_KEYPOINTS, SKELETON
from tasks.errors import ConfigError, GesturebotError, InputError, InvariantError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class JointLimit:
    """Position limits (rad) and velocity limit (rad/s) of one joint, from the URDF."""

    lower: float
    upper: float
    velocity: float

    def clamp(self, value: float) -> float:
        return min(max(value, self.lower), self.upper)


# ROS pepper_description URDF (the same values as qibullet's pepper.urdf; DESIGN.md).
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


@dataclass(frozen=True)
class RetargetConfig:
    """How vectors become angles.

    hold_tolerance_deg: an angle keeps its previous value when holding it costs at most this
        much FK direction error. An undefined angle (a shoulder pitch with the arm along the
        pitch axis, an elbow yaw with the forearm along the yaw axis) costs nothing to hold, so
        it always holds; the same rule keeps the two shoulder solutions from flipping. Raise it
        (e.g. 1-2 deg) for smoother robot motion near those axes, at that cost in accuracy.
    refine_iterations: alternating pitch/roll (yaw/roll) projections after clamping, each one
        the exact best angle given the other, so a clamped pose is the closest one reachable.
    """

    hold_tolerance_deg: float = 0.005
    refine_iterations: int = 4

    def __post_init__(self) -> None:
        if not 0.0 <= self.hold_tolerance_deg <= 45.0:
            raise ConfigError(
                f"RetargetConfig.hold_tolerance_deg={self.hold_tolerance_deg}: use [0, 45]")
        if self.refine_iterations < 1:
            raise ConfigError("RetargetConfig.refine_iterations must be >= 1")


@dataclass(frozen=True)
class RetargetResult:
    """Angles per frame and how far the (clamped) robot is from what was asked.

    angles (T, J) rad in JOINT_NAMES order; deviation_deg (T, C) in CHAINS order: the angle
    between the requested direction and the robot's FK direction (NaN only where the input
    gave no direction, e.g. a zero vector of a degenerate frame); clamped/held (T, J): a limit
    was active / the angle was undefined and held its previous value.
    """

    angles: np.ndarray
    deviation_deg: np.ndarray
    clamped: np.ndarray
    held: np.ndarray
    requested: np.ndarray  # (T, C, 3) unit directions in the base frame (NaN: not requested)

    def joint(self, name: str) -> np.ndarray:
        return self.angles[:, JOINT_NAMES.index(name)]

    def report(self) -> list[dict[str, Any]]:
        """One row per frame: deviation per chain (deg) and the joints clamped or held."""
        rows = []
        for t in range(self.angles.shape[0]):
            row: dict[str, Any] = {"frame": t}
            for c, chain in enumerate(CHAINS):
                value = self.deviation_deg[t, c]
                row[f"{chain}_deviation_deg"] = None if np.isnan(value) else float(value)
            row["clamped"] = [n for j, n in enumerate(JOINT_NAMES) if self.clamped[t, j]]
            row["held"] = [n for j, n in enumerate(JOINT_NAMES) if self.held[t, j]]
            rows.append(row)
        return rows

    def summary(self) -> dict[str, float]:
        """Mean/max deviation per chain (deg) and the fraction of frames with a clamped joint."""
        out: dict[str, float] = {}
        for c, chain in enumerate(CHAINS):
            values = self.deviation_deg[:, c]
            finite = values[~np.isnan(values)]
            out[f"{chain}_mean_deg"] = float(finite.mean()) if finite.size else 0.0
            out[f"{chain}_max_deg"] = float(finite.max()) if finite.size else 0.0
        out["clamped_frame_fraction"] = float(self.clamped.any(axis=1).mean()) \
            if self.clamped.size else 0.0
        return out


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


# ---------------------------------------------------------------------------------------------
# Inverse kinematics, one frame at a time (a held angle feeds the next frame). Scalar math:
# a frame is a handful of 3x3 products, and numpy's per-call overhead dominates at that size.


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (rad) between two unit vectors."""
    cx = a[1] * b[2] - a[2] * b[1]
    cy = a[2] * b[0] - a[0] * b[2]
    cz = a[0] * b[1] - a[1] * b[0]
    return math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz),
                      a[0] * b[0] + a[1] * b[1] + a[2] * b[2])


def _clamp(name: str, value: float) -> tuple[float, bool]:
    limit = PEPPER_LIMITS[name]
    clamped = limit.clamp(value)
    return clamped, clamped != value


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


_LEFT_ARM = ("LShoulderPitch", "LShoulderRoll", "LElbowYaw", "LElbowRoll")
_UPPER_DIR = LEFT_UPPER_ARM_LINK / np.linalg.norm(LEFT_UPPER_ARM_LINK)
_ELBOW_OFFSET = _ry(ELBOW_YAW_PITCH_OFFSET)


@dataclass
class _ArmSolution:
    """Left-convention arm angles (pitch, roll, yaw, elbow roll), FK error (rad) and flags."""

    angles: tuple[float, float, float, float]
    error: float
    clamped: tuple[bool, bool, bool, bool]
    held: tuple[bool, bool, bool, bool]

    def jump(self, previous: Sequence[float]) -> float:
        return sum(abs(a - p) for a, p in zip(self.angles, previous, strict=True))


def _best_pitch(u: np.ndarray, roll: float) -> float:
    """Shoulder pitch maximising u . Ry(p) Rz(roll) d (exact when reachable)."""
    d = _UPPER_DIR
    a = d[0] * math.cos(roll) - d[1] * math.sin(roll)
    c = d[2]
    return math.atan2(c * u[0] - a * u[2], a * u[0] + c * u[2])


def _best_roll(u: np.ndarray, pitch: float) -> float:
    """Shoulder roll maximising u . Ry(pitch) Rz(r) d."""
    d = _UPPER_DIR
    w = _ry(-pitch) @ u
    return math.atan2(w[1] * d[0] - w[0] * d[1], w[0] * d[0] + w[1] * d[1])


def _shoulder(u: np.ndarray, roll: float, pitch: float | None,
              iterations: int) -> tuple[float, float, bool, bool]:
    """Clamped (pitch, roll) near a start roll; pitch=None solves it, a float holds it.

    Alternating exact projections (best pitch given roll, best roll given pitch), each clamped,
    so a pose outside the limits ends at the closest reachable one.
    """
    roll, roll_clamped = _clamp("LShoulderRoll", _wrap(roll))
    held = pitch is not None
    pitch_value, pitch_clamped = (pitch, False) if held else (0.0, False)
    for i in range(iterations):
        if not held:
            pitch_value, pitch_clamped = _clamp("LShoulderPitch", _best_pitch(u, roll))
        if i > 0 or held or pitch_clamped or roll_clamped:
            roll, roll_clamped = _clamp("LShoulderRoll", _best_roll(u, pitch_value))
        if not (held or pitch_clamped or roll_clamped):
            break
    return pitch_value, roll, pitch_clamped, roll_clamped


def _elbow(g: np.ndarray, yaw: float | None, iterations: int) -> tuple[float, float, bool, bool]:
    """Clamped left elbow (yaw, roll) for the forearm g in the elbow-yaw frame.

    g = Rx(yaw) Rz(roll) x = (cos r, sin r cos y, sin r sin y). yaw=None solves it: the left
    arm's negative roll gives yaw = atan2(-gz, -gy); the mirror (positive roll, yaw + pi) is
    outside the left roll range and only matters after clamping, which the alternating
    projections handle. A float holds the yaw.
    """
    held = yaw is not None
    yaw_value = yaw if held else math.atan2(-g[2], -g[1])
    yaw_clamped = roll_clamped = False
    roll = 0.0
    for i in range(iterations):
        if i > 0:
            s = math.sin(roll)
            yaw_value = math.atan2(s * g[2], s * g[1])
        yaw_value, clamped_now = _clamp("LElbowYaw", yaw_value)
        yaw_clamped = yaw_clamped or clamped_now
        roll = math.atan2(math.cos(yaw_value) * g[1] + math.sin(yaw_value) * g[2], g[0])
        roll, roll_clamped = _clamp("LElbowRoll", roll)
        if held or not (yaw_clamped or roll_clamped):
            break
    return yaw_value, roll, yaw_clamped, roll_clamped


def _solve_left_arm(upper: np.ndarray, fore: np.ndarray, prev: Sequence[float],
                    config: RetargetConfig) -> _ArmSolution:
    """Left-arm angles for torso-frame unit directions (see RetargetConfig for the choice).

    Shoulder candidates: the two exact roll solutions of u_y = A sin(roll + phase) and one
    holding the previous pitch; elbow candidates: the exact yaw and the previous yaw. Every
    combination is clamped and scored by FK error; within hold_tolerance_deg of the best, the
    one closest to the previous frame wins, so an undefined angle (one that does not change the
    FK) keeps its value and the two shoulder solutions do not flip back and forth.
    """
    prev_pitch, _, prev_yaw, _ = prev
    d = _UPPER_DIR
    amplitude, phase = math.hypot(d[0], d[1]), math.atan2(d[1], d[0])
    s = math.asin(max(-1.0, min(1.0, upper[1] / amplitude)))
    shoulders = [
        (*_shoulder(upper, s - phase, None, config.refine_iterations), False),
        (*_shoulder(upper, math.pi - s - phase, None, config.refine_iterations), False),
        (*_shoulder(upper, s - phase, prev_pitch, config.refine_iterations), True),
    ]
    candidates = []
    for pitch, roll, pitch_clamped, roll_clamped, pitch_held in shoulders:
        shoulder = _ry(pitch) @ _rz(roll)
        got_upper = shoulder @ d
        upper_error = _angle(got_upper, upper)
        g = (shoulder @ _ELBOW_OFFSET).T @ fore
        for yaw_hold in (None, prev_yaw):
            yaw, elbow, yaw_clamped, elbow_clamped = _elbow(g, yaw_hold,
                                                            config.refine_iterations)
            local = np.array([math.cos(elbow), math.sin(elbow) * math.cos(yaw),
                              math.sin(elbow) * math.sin(yaw)])
            candidates.append(_ArmSolution(
                angles=(pitch, roll, yaw, elbow),
                error=upper_error + _angle(local, g),
                clamped=(pitch_clamped, roll_clamped, yaw_clamped, elbow_clamped),
                held=(pitch_held, False, yaw_hold is not None, False),
            ))
    best = min(c.error for c in candidates)
    tolerance = math.radians(config.hold_tolerance_deg)
    good = [c for c in candidates if c.error <= best + tolerance]
    return min(good, key=lambda c: (c.jump(prev), c.error))


def requested_directions(vectors: np.ndarray) -> np.ndarray:
    """Paper-frame keypoint vectors (T, 12, 3) -> requested unit directions (T, C, 3), base frame.

    A zero (degenerate) vector gives NaN: nothing was requested for that chain in that frame.
    """
    picked = vectors[:, [SKELETON.index(CHAIN_KEYPOINT[c]) for c in CHAINS], :]
    directions = picked @ PAPER_TO_PEPPER.T  # (T, C, 3)
    norms = np.linalg.norm(directions, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norms > 1e-9, directions / norms, np.nan)


def _check_vectors(vectors: np.ndarray) -> np.ndarray:
    v = np.asarray(vectors, dtype=np.float64)
    if v.ndim != 3 or v.shape[1:] != (N_KEYPOINTS, 3):
        raise InputError(
            f"retarget: keypoint vectors must have shape (T, {N_KEYPOINTS}, 3), got {v.shape}; "
            "reshape 36-D frames with frames.reshape(-1, 12, 3)"
        )
    if not np.isfinite(v).all():
        raise InputError("retarget: keypoint vectors hold NaN/inf; drop or repair those frames")
    return v


def _pick(exact: float, previous: float, costs: tuple[float, float],
          tolerance: float) -> tuple[float, bool]:
    """The exact angle, or the previous one when holding it costs at most `tolerance`."""
    exact_cost, held_cost = costs
    return (previous, True) if held_cost <= exact_cost + tolerance else (exact, False)


def retarget(vectors: np.ndarray, config: RetargetConfig | None = None,
             previous: Mapping[str, float] | None = None) -> RetargetResult:
    """Vector-normalised keypoints (T, 12, 3), paper frame -> Pepper angles and a deviation report.

    `previous` is the pose before the first frame (default NEUTRAL_POSE): what undefined angles
    hold and what the shoulder tie-break stays close to.
    """
    config = config or RetargetConfig()
    requested = requested_directions(_check_vectors(vectors))
    n_frames = requested.shape[0]
    index = {n: j for j, n in enumerate(JOINT_NAMES)}
    angles = np.zeros((n_frames, len(JOINT_NAMES)))
    clamped = np.zeros_like(angles, dtype=bool)
    held = np.zeros_like(angles, dtype=bool)
    prev = dict(NEUTRAL_POSE if previous is None else previous)
    tolerance = math.radians(config.hold_tolerance_deg)
    up = np.array([0.0, 0.0, 1.0])
    for t in range(n_frames):
        pose = dict(prev)  # fixed joints and undefined angles keep their previous value
        flags_c: dict[str, bool] = {}
        flags_h: dict[str, bool] = {}
        want = dict(zip(CHAINS, requested[t], strict=True))

        trunk = want["torso"]
        if np.isnan(trunk).any():
            flags_h.update(HipRoll=True, HipPitch=True)
        else:
            # torso up = Ry(-pitch) Rx(-roll) z = (-cos r sin p, sin r, cos r cos p)
            pose["HipRoll"], flags_c["HipRoll"] = _clamp(
                "HipRoll", math.asin(max(-1.0, min(1.0, trunk[1]))))
            exact, flags_c["HipPitch"] = _clamp("HipPitch", math.atan2(-trunk[0], trunk[2]))
            costs = tuple(_angle(_ry(-p) @ _rx(-pose["HipRoll"]) @ up, trunk)
                          for p in (exact, prev["HipPitch"]))
            pose["HipPitch"], flags_h["HipPitch"] = _pick(exact, prev["HipPitch"], costs,
                                                          tolerance)
        torso = _ry(-pose["KneePitch"]) @ _ry(-pose["HipPitch"]) @ _rx(-pose["HipRoll"])

        head = want["head"]
        if np.isnan(head).any():
            flags_h["HeadPitch"] = True
        else:
            local = _rz(-pose["HeadYaw"]) @ torso.T @ head
            exact, flags_c["HeadPitch"] = _clamp("HeadPitch", math.atan2(local[0], local[2]))
            costs = tuple(_angle(_ry(p) @ up, local) for p in (exact, prev["HeadPitch"]))
            pose["HeadPitch"], flags_h["HeadPitch"] = _pick(exact, prev["HeadPitch"], costs,
                                                            tolerance)

        for side, chain in (("L", "left"), ("R", "right")):
            names = [f"{side}ShoulderPitch", f"{side}ShoulderRoll", f"{side}ElbowYaw",
                     f"{side}ElbowRoll"]
            upper, fore = want[f"{chain}_upper_arm"], want[f"{chain}_forearm"]
            if np.isnan(upper).any() or np.isnan(fore).any():
                flags_h.update(dict.fromkeys(names, True))
                continue
            upper, fore = torso.T @ upper, torso.T @ fore
            # The right arm is solved as a mirrored left arm: mirror the targets and the
            # previous angles (pitch unchanged, roll/yaw negated), then mirror back.
            sign = (1.0, -1.0, -1.0, -1.0) if side == "R" else (1.0, 1.0, 1.0, 1.0)
            if side == "R":
                upper, fore = MIRROR_Y @ upper, MIRROR_Y @ fore
            sol = _solve_left_arm(upper, fore,
                                  [pose[n] * s for n, s in zip(names, sign, strict=True)],
                                  config)
            for k, name in enumerate(names):
                pose[name] = sol.angles[k] * sign[k]
                flags_c[name] = sol.clamped[k]
                flags_h[name] = sol.held[k]

        angles[t] = [pose[n] for n in JOINT_NAMES]
        for name, value in flags_c.items():
            clamped[t, index[name]] = value
        for name, value in flags_h.items():
            held[t, index[name]] = value
        prev = pose
    deviation = angle_between_deg(forward_kinematics(angles), requested)
    return RetargetResult(angles=angles, deviation_deg=deviation, clamped=clamped, held=held,
                          requested=requested)

# ---------------------------------------------------------------------------------------------
# Key frames and interpolation (paper VI-A: one frame in ten, then interpolate)

INTERPOLATIONS = ("linear", "pchip")


def key_frame_indices(n_frames: int, key_every: int) -> np.ndarray:
    """Every `key_every`-th frame from 0, plus the last frame so the motion ends where it should."""
    if n_frames < 1:
        raise InputError("key frames: the sequence has no frames")
    if key_every < 1:
        raise ConfigError(f"key_every={key_every} must be >= 1 (the paper uses 10)")
    keys = np.arange(0, n_frames, key_every)
    if keys[-1] != n_frames - 1:
        keys = np.append(keys, n_frames - 1)
    return keys


def interpolate_angles(key_times: np.ndarray, key_angles: np.ndarray, times: np.ndarray,
                       method: str = "linear") -> np.ndarray:
    """Angles (T, J) at `times` from key frames (K, J): linear or shape-preserving cubic."""
    if method not in INTERPOLATIONS:
        raise ConfigError(f"interpolation {method!r}: use one of {INTERPOLATIONS}")
    if len(key_times) == 1:
        return np.repeat(key_angles, len(times), axis=0)
    if method == "linear":
        return np.stack([np.interp(times, key_times, key_angles[:, j])
                         for j in range(key_angles.shape[1])], axis=1)
    from scipy.interpolate import PchipInterpolator  # PCHIP never overshoots: stays in limits

    return PchipInterpolator(key_times, key_angles, axis=0)(times)


@dataclass(frozen=True)
class KeyRateError:
    """Arm direction error (deg; both upper arms and forearms pooled) of 1 key in `key_every`.

    Arms only: they carry the gestures, and pooling in the nearly still trunk and head would
    dilute the figure.

    `*_vs_request` compares the interpolated robot with the requested directions (what a viewer
    sees); `*_vs_full_rate` compares it with retargeting every frame (the aliasing alone).
    """

    key_every: int
    interpolation: str
    mean_vs_request: float
    max_vs_request: float
    mean_vs_full_rate: float
    p95_vs_full_rate: float
    max_vs_full_rate: float


def key_rate_error(result: RetargetResult, key_every: int, fps: float = FPS,
                   interpolation: str = "linear") -> KeyRateError:
    """Measure what key-frame subsampling + interpolation costs against per-frame retargeting."""
    n = result.angles.shape[0]
    keys = key_frame_indices(n, key_every)
    times = np.arange(n) / fps
    angles = interpolate_angles(times[keys], result.angles[keys], times, interpolation)
    arms = [CHAINS.index(c) for c in ARM_CHAINS]
    got = forward_kinematics(angles)[:, arms]
    vs_request = angle_between_deg(got, result.requested[:, arms])
    vs_full = angle_between_deg(got, forward_kinematics(result.angles)[:, arms])
    finite = vs_request[~np.isnan(vs_request)]
    return KeyRateError(
        key_every=key_every, interpolation=interpolation,
        mean_vs_request=float(finite.mean()) if finite.size else 0.0,
        max_vs_request=float(finite.max()) if finite.size else 0.0,
        mean_vs_full_rate=float(vs_full.mean()),
        p95_vs_full_rate=float(np.percentile(vs_full, 95)),
        max_vs_full_rate=float(vs_full.max()),
    )


# ---------------------------------------------------------------------------------------------
# NAOqi timeline (ALMotion.angleInterpolation(names, angleLists, timeLists, isAbsolute))


@dataclass(frozen=True)
class TimelineConfig:
    """How key frames become an angleInterpolation timeline.

    key_every: keep one frame in this many (paper VI-A: 10); 1 sends every frame.
    speed_fraction: allowed mean speed between two keys as a fraction of the URDF velocity
        limit. NAOqi interpolates between keys with smooth (eased) curves whose peak speed is
        up to 1.5x the mean, so 2/3 keeps the peak within the limit.
    lead_in_s: time of the first key. None: long enough for any joint to travel its whole range
        within the speed limits, so the first key is safe from whatever pose the robot is in.
    """

    fps: float = FPS
    key_every: int = 10
    speed_fraction: float = 2.0 / 3.0
    lead_in_s: float | None = None

    def __post_init__(self) -> None:
        if self.fps <= 0:
            raise ConfigError(f"TimelineConfig.fps={self.fps} must be > 0")
        if self.key_every < 1:
            raise ConfigError(f"TimelineConfig.key_every={self.key_every} must be >= 1")
        if not 0.0 < self.speed_fraction <= 1.0:
            raise ConfigError(f"TimelineConfig.speed_fraction={self.speed_fraction}: use (0, 1]")
        if self.lead_in_s is not None and self.lead_in_s <= 0:
            raise ConfigError("TimelineConfig.lead_in_s must be > 0 (NAOqi needs times > 0)")

    def max_speed(self, joint: str) -> float:
        return PEPPER_LIMITS[joint].velocity * self.speed_fraction

    @property
    def first_key_s(self) -> float:
        if self.lead_in_s is not None:
            return self.lead_in_s
        return max((lim.upper - lim.lower) / self.max_speed(name)
                   for name, lim in PEPPER_LIMITS.items())


@dataclass(frozen=True)
class Timeline:
    """angleInterpolation arguments: per joint a list of angles (rad) and of times (s)."""

    names: tuple[str, ...]
    angle_lists: tuple[tuple[float, ...], ...]
    time_lists: tuple[tuple[float, ...], ...]
    speed_limited: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        return {
            "names": list(self.names),
            "angleLists": [list(a) for a in self.angle_lists],
            "timeLists": [list(t) for t in self.time_lists],
            "isAbsolute": True,
            "speedLimited": list(self.speed_limited),
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Timeline:
        try:
            return cls(
                names=tuple(data["names"]),
                angle_lists=tuple(tuple(float(x) for x in a) for a in data["angleLists"]),
                time_lists=tuple(tuple(float(x) for x in t) for t in data["timeLists"]),
                speed_limited=tuple(data.get("speedLimited", ())),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"timeline JSON is not angleInterpolation-shaped: {exc}; expected "
                             "names, angleLists and timeLists") from None

    def write(self, path: str | Path) -> Path:
        out = Path(path)
        out.write_text(json.dumps(self.to_json(), indent=1))
        return out


def build_timeline(angles: np.ndarray, config: TimelineConfig | None = None) -> Timeline:
    """Per-frame angles (T, J) -> key frames, speed-limited, as a validated Timeline."""
    config = config or TimelineConfig()
    angles = np.asarray(angles, dtype=np.float64)
    keys = key_frame_indices(angles.shape[0], config.key_every)
    times = config.first_key_s + keys / config.fps
    key_angles = angles[keys].copy()
    limited = []
    for j, name in enumerate(JOINT_NAMES):
        # A jump faster than the limit is rate-limited towards the target (the robot lags
        # rather than faults); the joint is listed in `speed_limited`.
        step = config.max_speed(name) * np.diff(times) * (1.0 - 1e-9)
        column = key_angles[:, j]
        hit = False
        for k in range(1, len(column)):
            delta = column[k] - column[k - 1]
            if abs(delta) > step[k - 1]:
                column[k] = column[k - 1] + math.copysign(step[k - 1], delta)
                hit = True
        if hit:
            limited.append(name)
        lim = PEPPER_LIMITS[name]
        key_angles[:, j] = np.clip(column, lim.lower, lim.upper)
    timeline = Timeline(
        names=JOINT_NAMES,
        angle_lists=tuple(tuple(float(a) for a in key_angles[:, j])
                          for j in range(len(JOINT_NAMES))),
        time_lists=tuple(tuple(float(t) for t in times) for _ in JOINT_NAMES),
        speed_limited=tuple(limited),
    )
    validate_timeline(timeline, config)
    return timeline


def timeline_problems(timeline: Timeline, config: TimelineConfig | None = None) -> list[str]:
    """Every way the timeline breaks Pepper's limits or angleInterpolation's contract."""
    config = config or TimelineConfig()
    problems = []
    if len(timeline.angle_lists) != len(timeline.names) or \
            len(timeline.time_lists) != len(timeline.names):
        return [f"{len(timeline.names)} names but {len(timeline.angle_lists)} angle lists and "
                f"{len(timeline.time_lists)} time lists"]
    for name, values, times in zip(timeline.names, timeline.angle_lists, timeline.time_lists,
                                   strict=True):
        if name not in PEPPER_LIMITS:
            problems.append(f"{name}: not a Pepper joint")
            continue
        lim = PEPPER_LIMITS[name]
        a, t = np.asarray(values, dtype=np.float64), np.asarray(times, dtype=np.float64)
        if a.shape != t.shape or a.size == 0:
            problems.append(f"{name}: {a.size} angles for {t.size} times")
            continue
        if not (np.isfinite(a).all() and np.isfinite(t).all()):
            problems.append(f"{name}: NaN or inf")
            continue
        if t[0] <= 0 or (np.diff(t) <= 0).any():
            problems.append(f"{name}: times must be > 0 and strictly increasing")
            continue
        if (a < lim.lower - 1e-9).any() or (a > lim.upper + 1e-9).any():
            problems.append(f"{name}: angle {a.min():.4f}..{a.max():.4f} outside "
                            f"[{lim.lower}, {lim.upper}]")
        if a.size > 1:
            speed = np.abs(np.diff(a)) / np.diff(t)
            if speed.max() > config.max_speed(name) + 1e-9:
                problems.append(f"{name}: {speed.max():.3f} rad/s between keys exceeds "
                                f"{config.max_speed(name):.3f} ({config.speed_fraction:.2f} of "
                                f"the URDF's {lim.velocity})")
    return problems


def validate_timeline(timeline: Timeline, config: TimelineConfig | None = None) -> None:
    """Raise InvariantError naming every problem of the timeline (see timeline_problems)."""
    problems = timeline_problems(timeline, config)
    if problems:
        raise InvariantError("Pepper timeline: " + "; ".join(problems))


# ---------------------------------------------------------------------------------------------
# Pepper's body as the paper's 12 keypoints, to show the robot beside the avatar

TORSO_TO_BELLY = np.array([2e-05, 0.0, -0.139])  # HipRoll joint origin (URDF): the hips' pivot
TORSO_TO_NECK = np.array([-0.038, 0.0, 0.1699])  # HeadYaw joint origin
LEFT_SHOULDER_OFFSET = np.array([-0.057, 0.14974, 0.08682])  # LShoulderPitch joint origin
HEAD_HEIGHT_M = 0.2  # neck joint to the top of Pepper's head (approximate, for drawing)
# Pepper has a wheeled base, not legs: "hips" at fixed points on it, below the hip pivot.
BASE_HIPS = {"left_hip": np.array([0.0, 0.1, -0.12]), "right_hip": np.array([0.0, -0.1, -0.12])}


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


def timeline_angles(timeline: Timeline, n_frames: int, fps: float = FPS,
                    interpolation: str = "linear") -> np.ndarray:
    """Per-frame angles (n_frames, J) the robot passes through, times relative to the first key."""
    times = np.asarray(timeline.time_lists[0])
    keys = np.stack([np.asarray(a) for a in timeline.angle_lists], axis=1)  # (K, J)
    order = [timeline.names.index(n) for n in JOINT_NAMES]
    return interpolate_angles(times - times[0], keys[:, order], np.arange(n_frames) / fps,
                              interpolation)


# ---------------------------------------------------------------------------------------------
# Playback on a robot (STYLE.md rule 9: a small interface; the real one talks NAOqi via `qi`)


class RobotError(GesturebotError):
    """The robot cannot be used: `qi` missing, robot unreachable, or ALMotion refused."""


class Robot(Protocol):
    def play(self, timeline: Timeline) -> None: ...


@dataclass(frozen=True)
class NaoqiRobot:
    """A Pepper reached through NAOqi (`pip install 'gesturebot[robot]'`), e.g. tcp://host:9559."""

    url: str

    def play(self, timeline: Timeline) -> None:
        try:
            import qi  # optional extra `robot`
        except ImportError:
            raise RobotError(
                "playing on a robot needs the `qi` package: pip install 'gesturebot[robot]' "
                "(or leave out --robot to only write the timeline)"
            ) from None
        session = qi.Session()
        try:
            session.connect(self.url)
        except RuntimeError as exc:
            raise RobotError(
                f"cannot reach the robot at {self.url}: {exc}; check that it is on, on this "
                "network, and that the address looks like tcp://<robot-ip>:9559"
            ) from None
        motion = session.service("ALMotion")
        motion.wakeUp()  # a resting robot has its motors off and would not move
        log.info("playing %d joints on %s", len(timeline.names), self.url)
        motion.angleInterpolation(list(timeline.names), [list(a) for a in timeline.angle_lists],
                                  [list(t) for t in timeline.time_lists], True)
