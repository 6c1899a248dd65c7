"""Robot bridges for live sessions: each motion step's Pepper key frames go to a robot.

* `NaoqiStream` sends them to a real Pepper through NAOqi (``gesturebot serve --robot
  tcp://<robot>:9559``, needs ``gesturebot[robot]``): ``ALMotion.angleInterpolation`` posted
  without blocking, times relative to now, so each step's keys replace nothing already playing
  and arrive before they are due.
* `SimulatedPepper` plays the same commands against the URDF model of tasks/pepper/
  (limits, velocities, forward kinematics) and records every way they break the robot's rules:
  a key that arrives after its time, an angle outside its limits, a joint asked to move faster
  than its URDF velocity, times that do not increase. Tests use it in place of the robot.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field

import numpy as np

from tasks.pepper import JOINT_NAMES, PEPPER_LIMITS, NaoqiRobot, forward_kinematics
from tasks.serve.session import Step

log = logging.getLogger(__name__)


@dataclass
class SimulatedPepper:
    """A Pepper that checks timing and limits of what it is asked to play."""

    problems: list[str] = field(default_factory=list)
    times: list[float] = field(default_factory=list)  # session time of each key
    angles: list[np.ndarray] = field(default_factory=list)  # (J,) per key
    arrivals: list[float] = field(default_factory=list)  # session time each key arrived
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def play(self, step: Step, now_s: float) -> None:
        with self._lock:
            for t, a in zip(step.key_times_s, step.key_angles, strict=True):
                self._check(float(t), np.asarray(a, dtype=np.float64), now_s)
                self.times.append(float(t))
                self.angles.append(np.asarray(a, dtype=np.float64))
                self.arrivals.append(now_s)

    def _check(self, t: float, a: np.ndarray, now_s: float) -> None:
        if t <= now_s:
            self.problems.append(f"key at {t:.3f} s arrived late, at {now_s:.3f} s")
        if a.shape != (len(JOINT_NAMES),) or not np.isfinite(a).all():
            self.problems.append(f"key at {t:.3f} s: {a.shape} angles, or NaN")
            return
        for name, value in zip(JOINT_NAMES, a, strict=True):
            limit = PEPPER_LIMITS[name]
            if not limit.lower - 1e-9 <= value <= limit.upper + 1e-9:
                self.problems.append(f"{name} = {value:.4f} rad at {t:.3f} s is outside "
                                     f"[{limit.lower}, {limit.upper}]")
        if self.times:
            dt = t - self.times[-1]
            if dt <= 0:
                self.problems.append(f"key at {t:.3f} s is not after the previous key")
                return
            speed = np.abs(a - self.angles[-1]) / dt
            for name, value in zip(JOINT_NAMES, speed, strict=True):
                if value > PEPPER_LIMITS[name].velocity + 1e-9:
                    self.problems.append(f"{name} asked for {value:.3f} rad/s at {t:.3f} s, "
                                         f"above its URDF limit {PEPPER_LIMITS[name].velocity}")

    def arm_directions(self) -> np.ndarray:
        """(K, C, 3) the robot's link directions at each key (URDF forward kinematics)."""
        return forward_kinematics(np.stack(self.angles))

    @property
    def lead_s(self) -> np.ndarray:
        """How long before its time each key arrived."""
        return np.asarray(self.times) - np.asarray(self.arrivals)


class NaoqiStream:
    """Posts each step's Pepper keys to a robot's ALMotion through `tasks.pepper.NaoqiRobot`."""

    def __init__(self, url: str) -> None:
        self.robot = NaoqiRobot(url)
        self.robot.motion()  # connect now: a wrong address fails at start-up, not mid-session

    def play(self, step: Step, now_s: float) -> None:
        ahead = step.key_times_s - now_s
        if ahead[0] <= 0:
            log.warning("step %d reached the robot %.3f s late: skipped", step.index, -ahead[0])
            return
        times = [[float(t) for t in ahead]] * len(JOINT_NAMES)
        angles = [[float(a) for a in step.key_angles[:, j]] for j in range(len(JOINT_NAMES))]
        # posted: the session never waits for the robot; a later call blends into this one
        self.robot.post(JOINT_NAMES, angles, times)
