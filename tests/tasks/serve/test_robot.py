"""Robot bridges: the NAOqi stream's calls (a stand-in `qi` module) and the simulated Pepper."""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest

from tasks.pepper import JOINT_NAMES, NEUTRAL_POSE, PEPPER_LIMITS, RobotError
from tasks.serve.robot import NaoqiStream, SimulatedPepper
from tasks.serve.session import Step


def step(index: int, angles: np.ndarray, t0: float | None = None) -> Step:
    t0 = index * 0.4 if t0 is None else t0
    return Step(index, t0, "speaking", np.zeros((10, 12, 3)), np.array([t0 + 0.4]),
                angles[None], ("hi",), 1.0)


NEUTRAL = np.array([NEUTRAL_POSE[n] for n in JOINT_NAMES])


class _Motion:
    def __init__(self) -> None:
        self.calls: list[tuple] = []
        self.awake = False
        self.post = self

    def wakeUp(self) -> None:  # noqa: N802 - NAOqi's name
        self.awake = True

    def angleInterpolation(self, names, angles, times, absolute) -> None:  # noqa: N802
        self.calls.append((names, angles, times, absolute))


def _fake_qi(monkeypatch, reachable: bool = True) -> _Motion:
    motion = _Motion()

    class Session:
        def connect(self, url: str) -> None:
            if not reachable:
                raise RuntimeError("Connection refused")

        def service(self, name: str) -> _Motion:
            assert name == "ALMotion"
            return motion

    monkeypatch.setitem(sys.modules, "qi", types.SimpleNamespace(Session=Session))
    return motion


def test_naoqi_stream_posts_each_steps_keys_relative_to_now(monkeypatch):
    motion = _fake_qi(monkeypatch)
    stream = NaoqiStream("tcp://pepper.local:9559")
    assert motion.awake
    stream.play(step(3, NEUTRAL), now_s=1.0)  # key at 1.6 s, 0.6 s from now
    names, angles, times, absolute = motion.calls[-1]
    assert names == list(JOINT_NAMES) and absolute is True
    assert times[0] == [pytest.approx(0.6)] and len(angles) == len(JOINT_NAMES)
    stream.play(step(1, NEUTRAL), now_s=5.0)  # already past: skipped, never sent late
    assert len(motion.calls) == 1


def test_naoqi_stream_explains_a_missing_package_or_robot(monkeypatch):
    monkeypatch.setitem(sys.modules, "qi", None)
    with pytest.raises(RobotError, match=r"gesturebot\[robot\]"):
        NaoqiStream("tcp://x:9559")
    _fake_qi(monkeypatch, reachable=False)
    with pytest.raises(RobotError, match="cannot reach the robot at tcp://x:9559"):
        NaoqiStream("tcp://x:9559")


def test_the_simulated_pepper_flags_late_keys_limits_and_speed():
    robot = SimulatedPepper()
    robot.play(step(0, NEUTRAL), now_s=0.0)
    assert robot.problems == []
    robot.play(step(1, NEUTRAL), now_s=0.9)  # its key (0.8 s) is due before it arrived
    assert "arrived late" in robot.problems[-1]
    fast = NEUTRAL.copy()
    j = JOINT_NAMES.index("LShoulderPitch")
    fast[j] = NEUTRAL[j] + 1.5  # in 0.05 s: above the URDF velocity
    robot.play(step(2, fast, t0=0.45), now_s=0.5)
    assert any("LShoulderPitch asked for" in p for p in robot.problems)
    beyond = NEUTRAL.copy()
    beyond[j] = PEPPER_LIMITS["LShoulderPitch"].upper + 0.5
    robot.play(step(9, beyond), now_s=0.5)
    assert any("outside" in p for p in robot.problems)
    assert robot.arm_directions().shape[0] == 4
