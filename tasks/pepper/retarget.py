"""Inverse kinematics: the paper's keypoint vectors -> Pepper joint angles, within limits."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.skeleton import N_KEYPOINTS, SKELETON
from tasks.pepper.kinematics import angle_between_deg, forward_kinematics
from tasks.pepper.urdf import (
    CHAIN_KEYPOINT,
    CHAINS,
    ELBOW_YAW_PITCH_OFFSET,
    JOINT_NAMES,
    LEFT_UPPER_ARM_LINK,
    NEUTRAL_POSE,
    PAPER_TO_PEPPER,
    PEPPER_LIMITS,
)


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
# Inverse kinematics, one frame at a time (a held angle feeds the next frame). Scalar math on
# plain floats: a frame is a handful of 3x3 products, and numpy's per-call overhead (an array
# per rotation, a call per product) costs more than the arithmetic at that size. A vector is a
# tuple (x, y, z), a rotation a row-major tuple of 9.

Vec = tuple[float, float, float]
Mat = tuple[float, float, float, float, float, float, float, float, float]


def _rx(a: float) -> Mat:
    c, s = math.cos(a), math.sin(a)
    return (1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)


def _ry(a: float) -> Mat:
    c, s = math.cos(a), math.sin(a)
    return (c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)


def _rz(a: float) -> Mat:
    c, s = math.cos(a), math.sin(a)
    return (c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)


def _mv(m: Mat, v: Sequence[float]) -> Vec:
    """m @ v."""
    x, y, z = v
    return (m[0] * x + m[1] * y + m[2] * z, m[3] * x + m[4] * y + m[5] * z,
            m[6] * x + m[7] * y + m[8] * z)


def _mtv(m: Mat, v: Sequence[float]) -> Vec:
    """m.T @ v."""
    x, y, z = v
    return (m[0] * x + m[3] * y + m[6] * z, m[1] * x + m[4] * y + m[7] * z,
            m[2] * x + m[5] * y + m[8] * z)


def _mm(a: Mat, b: Mat) -> Mat:
    """a @ b."""
    return (a[0] * b[0] + a[1] * b[3] + a[2] * b[6], a[0] * b[1] + a[1] * b[4] + a[2] * b[7],
            a[0] * b[2] + a[1] * b[5] + a[2] * b[8],
            a[3] * b[0] + a[4] * b[3] + a[5] * b[6], a[3] * b[1] + a[4] * b[4] + a[5] * b[7],
            a[3] * b[2] + a[4] * b[5] + a[5] * b[8],
            a[6] * b[0] + a[7] * b[3] + a[8] * b[6], a[6] * b[1] + a[7] * b[4] + a[8] * b[7],
            a[6] * b[2] + a[7] * b[5] + a[8] * b[8])


def _angle(a: Sequence[float], b: Sequence[float]) -> float:
    """Angle (rad) between two unit vectors."""
    cx = a[1] * b[2] - a[2] * b[1]
    cy = a[2] * b[0] - a[0] * b[2]
    cz = a[0] * b[1] - a[1] * b[0]
    return math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz),
                      a[0] * b[0] + a[1] * b[1] + a[2] * b[2])


_LIMITS = {name: (limit.lower, limit.upper) for name, limit in PEPPER_LIMITS.items()}


def _clamp(name: str, value: float) -> tuple[float, bool]:
    lower, upper = _LIMITS[name]
    clamped = lower if value < lower else upper if value > upper else value
    return clamped, clamped != value


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


_UPPER_DIR: Vec = tuple(float(x) for x in  # type: ignore[assignment]
                        LEFT_UPPER_ARM_LINK / np.linalg.norm(LEFT_UPPER_ARM_LINK))
_ELBOW_OFFSET = _ry(ELBOW_YAW_PITCH_OFFSET)
_UP: Vec = (0.0, 0.0, 1.0)


@dataclass
class _ArmSolution:
    """Left-convention arm angles (pitch, roll, yaw, elbow roll), FK error (rad) and flags."""

    angles: tuple[float, float, float, float]
    error: float
    clamped: tuple[bool, bool, bool, bool]
    held: tuple[bool, bool, bool, bool]

    def jump(self, previous: Sequence[float]) -> float:
        return sum(abs(a - p) for a, p in zip(self.angles, previous, strict=True))


def _best_pitch(u: Vec, roll: float) -> float:
    """Shoulder pitch maximising u . Ry(p) Rz(roll) d (exact when reachable)."""
    d = _UPPER_DIR
    a = d[0] * math.cos(roll) - d[1] * math.sin(roll)
    c = d[2]
    return math.atan2(c * u[0] - a * u[2], a * u[0] + c * u[2])


def _best_roll(u: Vec, pitch: float) -> float:
    """Shoulder roll maximising u . Ry(pitch) Rz(r) d."""
    d = _UPPER_DIR
    w = _mv(_ry(-pitch), u)
    return math.atan2(w[1] * d[0] - w[0] * d[1], w[0] * d[0] + w[1] * d[1])


def _shoulder(u: Vec, roll: float, pitch: float | None,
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


def _elbow(g: Vec, yaw: float | None, iterations: int) -> tuple[float, float, bool, bool]:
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


def _solve_left_arm(upper: Vec, fore: Vec, prev: Sequence[float],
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
        shoulder = _mm(_ry(pitch), _rz(roll))
        got_upper = _mv(shoulder, d)
        upper_error = _angle(got_upper, upper)
        g = _mtv(_mm(shoulder, _ELBOW_OFFSET), fore)
        for yaw_hold in (None, prev_yaw):
            yaw, elbow, yaw_clamped, elbow_clamped = _elbow(g, yaw_hold,
                                                            config.refine_iterations)
            local = (math.cos(elbow), math.sin(elbow) * math.cos(yaw),
                     math.sin(elbow) * math.sin(yaw))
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


def _undefined(direction: Sequence[float]) -> bool:
    """No direction was requested (NaN: a degenerate vector)."""
    return any(math.isnan(x) for x in direction)


def _pick(exact: float, previous: float, costs: tuple[float, float],
          tolerance: float) -> tuple[float, bool]:
    """The exact angle, or the previous one when holding it costs at most `tolerance`."""
    exact_cost, held_cost = costs
    return (previous, True) if held_cost <= exact_cost + tolerance else (exact, False)


def retarget(vectors: np.ndarray, config: RetargetConfig | None = None,
             previous: Mapping[str, float] | None = None,
             deviation: bool = True) -> RetargetResult:
    """Vector-normalised keypoints (T, 12, 3), paper frame -> Pepper angles and a deviation report.

    `previous` is the pose before the first frame (default NEUTRAL_POSE): what undefined angles
    hold and what the shoulder tie-break stays close to. `deviation=False` skips the report's
    forward kinematics (a third of the cost of one frame; the live service's keys need only the
    angles): `deviation_deg` is then NaN.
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
    up = _UP
    rows = requested.tolist()  # plain floats for the scalar math
    for t in range(n_frames):
        pose = dict(prev)  # fixed joints and undefined angles keep their previous value
        flags_c: dict[str, bool] = {}
        flags_h: dict[str, bool] = {}
        want = dict(zip(CHAINS, rows[t], strict=True))

        trunk = want["torso"]
        if _undefined(trunk):
            flags_h.update(HipRoll=True, HipPitch=True)
        else:
            # torso up = Ry(-pitch) Rx(-roll) z = (-cos r sin p, sin r, cos r cos p)
            pose["HipRoll"], flags_c["HipRoll"] = _clamp(
                "HipRoll", math.asin(max(-1.0, min(1.0, trunk[1]))))
            exact, flags_c["HipPitch"] = _clamp("HipPitch", math.atan2(-trunk[0], trunk[2]))
            costs = tuple(_angle(_mv(_mm(_ry(-p), _rx(-pose["HipRoll"])), up), trunk)
                          for p in (exact, prev["HipPitch"]))
            pose["HipPitch"], flags_h["HipPitch"] = _pick(exact, prev["HipPitch"], costs,
                                                          tolerance)
        torso = _mm(_mm(_ry(-pose["KneePitch"]), _ry(-pose["HipPitch"])),
                    _rx(-pose["HipRoll"]))

        head = want["head"]
        if _undefined(head):
            flags_h["HeadPitch"] = True
        else:
            local = _mv(_rz(-pose["HeadYaw"]), _mtv(torso, head))
            exact, flags_c["HeadPitch"] = _clamp("HeadPitch", math.atan2(local[0], local[2]))
            costs = tuple(_angle(_mv(_ry(p), up), local) for p in (exact, prev["HeadPitch"]))
            pose["HeadPitch"], flags_h["HeadPitch"] = _pick(exact, prev["HeadPitch"], costs,
                                                            tolerance)

        for side, chain in (("L", "left"), ("R", "right")):
            names = [f"{side}ShoulderPitch", f"{side}ShoulderRoll", f"{side}ElbowYaw",
                     f"{side}ElbowRoll"]
            upper, fore = want[f"{chain}_upper_arm"], want[f"{chain}_forearm"]
            if _undefined(upper) or _undefined(fore):
                flags_h.update(dict.fromkeys(names, True))
                continue
            upper, fore = _mtv(torso, upper), _mtv(torso, fore)
            # The right arm is solved as a mirrored left arm: mirror the targets and the
            # previous angles (pitch unchanged, roll/yaw negated), then mirror back.
            sign = (1.0, -1.0, -1.0, -1.0) if side == "R" else (1.0, 1.0, 1.0, 1.0)
            if side == "R":  # mirrored in the xz plane (urdf.MIRROR_Y): y negated
                upper, fore = (upper[0], -upper[1], upper[2]), (fore[0], -fore[1], fore[2])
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
    report = angle_between_deg(forward_kinematics(angles), requested) if deviation else \
        np.full(requested.shape[:2], np.nan)
    return RetargetResult(angles=angles, deviation_deg=report, clamped=clamped, held=held,
                          requested=requested)
