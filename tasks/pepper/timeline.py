"""Key frames, interpolation and the NAOqi timeline (paper VI-A: one frame in ten)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from storage_schemas.core.errors import ConfigError, InputError, InvariantError
from storage_schemas.core.skeleton import FPS
from tasks.pepper.kinematics import angle_between_deg, forward_kinematics
from tasks.pepper.retarget import RetargetResult
from tasks.pepper.urdf import ARM_CHAINS, CHAINS, JOINT_NAMES, PEPPER_LIMITS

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



def timeline_angles(timeline: Timeline, n_frames: int, fps: float = FPS,
                    interpolation: str = "linear") -> np.ndarray:
    """Per-frame angles (n_frames, J) the robot passes through, times relative to the first key."""
    times = np.asarray(timeline.time_lists[0])
    keys = np.stack([np.asarray(a) for a in timeline.angle_lists], axis=1)  # (K, J)
    order = [timeline.names.index(n) for n in JOINT_NAMES]
    return interpolate_angles(times - times[0], keys[:, order], np.arange(n_frames) / fps,
                              interpolation)
