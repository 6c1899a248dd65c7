"""Pepper retargeting: FK round trip, clamping, holds, key frames, timeline, robot errors."""

from __future__ import annotations

import json
import sys
import types

import numpy as np
import pytest

from storage_schemas.core.errors import ConfigError, InputError, InvariantError
from storage_schemas.core.skeleton import SKELETON
from tasks import pepper as P
from tasks.pepper.retarget import _ry as _ry_tuple
from tasks.pepper.retarget import _rz as _rz_tuple

LOWER = np.array([P.PEPPER_LIMITS[n].lower for n in P.JOINT_NAMES])
UPPER = np.array([P.PEPPER_LIMITS[n].upper for n in P.JOINT_NAMES])


def random_poses(n: int, seed: int = 0) -> np.ndarray:
    """Random joint angles inside the limits, fixed joints at their neutral value."""
    angles = np.random.default_rng(seed).uniform(LOWER, UPPER, size=(n, len(P.JOINT_NAMES)))
    for name in P.FIXED_JOINTS:
        angles[:, P.JOINT_NAMES.index(name)] = P.NEUTRAL_POSE[name]
    return angles


def vectors_from_directions(directions: np.ndarray) -> np.ndarray:
    """Base-frame chain directions (T, C, 3) -> paper-frame keypoint vectors (T, 12, 3)."""
    vectors = np.zeros((directions.shape[0], len(SKELETON), 3))
    vectors[:, 1:] = [0.0, 0.0, 1.0]  # chains the robot does not use: any unit vector
    for c, chain in enumerate(P.CHAINS):
        # v_pepper = PAPER_TO_PEPPER v_paper, and the matrix is a rotation: inverse = transpose
        vectors[:, SKELETON.index(P.CHAIN_KEYPOINT[chain])] = directions[:, c] @ P.PAPER_TO_PEPPER
    return vectors


def paper_pose(**chains: tuple[float, float, float]) -> np.ndarray:
    """One frame of paper-frame vectors: upright body, arms down, overrides by chain keypoint."""
    v = np.zeros((len(SKELETON), 3))
    for name in SKELETON.names[1:]:
        v[SKELETON.index(name)] = [0.0, 0.0, 1.0]
    for name in ("left_elbow", "left_wrist", "right_elbow", "right_wrist", "left_hip",
                 "right_hip"):
        v[SKELETON.index(name)] = [0.0, 0.0, -1.0]
    for name, direction in chains.items():
        d = np.asarray(direction, dtype=float)
        v[SKELETON.index(name)] = d / np.linalg.norm(d)
    return v[None]


def test_paper_to_pepper_is_a_proper_rotation_mapping_left_and_facing():
    assert np.allclose(P.PAPER_TO_PEPPER @ P.PAPER_TO_PEPPER.T, np.eye(3))
    assert np.isclose(np.linalg.det(P.PAPER_TO_PEPPER), 1.0)
    # paper +x (towards the left shoulder) is Pepper's +y (left); the person faces paper -y,
    # which is Pepper's +x (forward)
    assert np.allclose(P.PAPER_TO_PEPPER @ [1, 0, 0], [0, 1, 0])
    assert np.allclose(P.PAPER_TO_PEPPER @ [0, -1, 0], [1, 0, 0])


def test_fk_of_retargeted_random_reachable_poses_matches_within_0_01_deg():
    angles = random_poses(600)
    directions = P.forward_kinematics(angles)
    result = P.retarget(vectors_from_directions(directions))
    error = P.angle_between_deg(P.forward_kinematics(result.angles), directions)
    assert error.max() < 0.01, f"worst {error.max():.5f} deg"
    assert np.allclose(result.deviation_deg, error, atol=1e-9)
    assert (result.angles >= LOWER - 1e-12).all() and (result.angles <= UPPER + 1e-12).all()


def test_arm_semantics_follow_pepper_conventions():
    forward = P.retarget(paper_pose(left_elbow=(0, -1, 0), left_wrist=(0, -1, 0)))
    down = P.retarget(paper_pose())
    up = P.retarget(paper_pose(left_elbow=(0, 0, 1), left_wrist=(0, 0, 1)))
    pitch = [r.joint("LShoulderPitch")[0] for r in (up, forward, down)]
    # ShoulderPitch: about -pi/2 raised, ~0 forward, about +pi/2 down (positive lowers the arm)
    assert pitch[0] < -1.3 and abs(pitch[1]) < 0.2 and pitch[2] > 1.3
    sideways = P.retarget(paper_pose(left_elbow=(1, 0, 0), left_wrist=(1, 0, 0)))
    assert sideways.joint("LShoulderRoll")[0] > 1.3  # left arm out to the left: roll > 0
    lean = P.retarget(paper_pose(chest=(0, -0.3, 1)))  # trunk leans towards where it faces
    assert lean.joint("HipPitch")[0] < -0.2  # negative HipPitch leans Pepper forward
    nod = P.retarget(paper_pose(head_top=(0, -0.4, 1)))
    assert nod.joint("HeadPitch")[0] > 0.3  # positive HeadPitch looks down


def test_unreachable_arm_across_the_body_is_clamped_reported_and_never_nan():
    # the left arm reaching across to the right (paper -x): Pepper's left roll stops at +0.5 deg
    frames = np.concatenate([
        paper_pose(left_elbow=(-1, -0.2, 0), left_wrist=(-1, 0, 0.2)),
        paper_pose(right_elbow=(1, 0, 0), right_wrist=(1, -1, 0)),
        paper_pose(left_elbow=(0.2, 1, -0.1), left_wrist=(0, 0, 1)),  # behind the back
        paper_pose(left_elbow=(0, 0, 1), left_wrist=(0, 0, -1)),  # forearm folded > 90 deg
    ])
    result = P.retarget(frames)
    assert np.isfinite(result.angles).all() and np.isfinite(result.deviation_deg).all()
    assert (result.angles >= LOWER - 1e-12).all() and (result.angles <= UPPER + 1e-12).all()
    left_upper = P.CHAINS.index("left_upper_arm")
    right_upper = P.CHAINS.index("right_upper_arm")
    assert result.deviation_deg[0, left_upper] > 20
    assert result.deviation_deg[1, right_upper] > 20
    assert result.clamped[0, P.JOINT_NAMES.index("LShoulderRoll")]
    assert result.clamped[1, P.JOINT_NAMES.index("RShoulderRoll")]
    # the elbow bends at most ~90 deg: the upper arm and forearm errors share the rest
    folded = result.deviation_deg[3, [P.CHAINS.index("left_upper_arm"),
                                      P.CHAINS.index("left_forearm")]]
    assert folded.sum() > 60
    rows = result.report()
    assert rows[0]["left_upper_arm_deviation_deg"] > 20 and "LShoulderRoll" in rows[0]["clamped"]
    assert result.summary()["clamped_frame_fraction"] == 1.0


def test_clamped_pose_is_the_closest_reachable_one():
    frames = paper_pose(left_elbow=(-1, -0.3, 0.1), left_wrist=(-1, -0.3, 0.1))
    result = P.retarget(frames)
    best = result.deviation_deg[0, P.CHAINS.index("left_upper_arm")]
    # no random pose inside the limits points the left upper arm closer to the request
    poses = random_poses(4000, seed=3)
    poses[:, [P.JOINT_NAMES.index("HipRoll"), P.JOINT_NAMES.index("HipPitch")]] = 0.0  # upright
    want = result.requested[0, P.CHAINS.index("left_upper_arm")]
    got = P.forward_kinematics(poses)[:, P.CHAINS.index("left_upper_arm")]
    assert best <= P.angle_between_deg(got, want).min() + 1e-6


def _ry(a: float) -> np.ndarray:
    return np.array(_ry_tuple(float(a))).reshape(3, 3)  # retarget's rotations are tuples


def _rz(a: float) -> np.ndarray:
    return np.array(_rz_tuple(float(a))).reshape(3, 3)


def test_undefined_elbow_yaw_holds_its_previous_value():
    angles = random_poses(1, seed=5)
    first = P.forward_kinematics(angles)
    # second frame: same upper arm, forearm along the elbow-yaw axis, where yaw is undefined
    j = {n: P.JOINT_NAMES.index(n) for n in P.JOINT_NAMES}
    torso = P.torso_rotation(angles[0, j["HipRoll"]], angles[0, j["HipPitch"]])
    shoulder = _ry(angles[0, j["LShoulderPitch"]]) @ _rz(angles[0, j["LShoulderRoll"]])
    yaw_axis = torso @ shoulder @ _ry(P.ELBOW_YAW_PITCH_OFFSET) @ [1.0, 0.0, 0.0]
    second = first.copy()
    second[0, P.CHAINS.index("left_forearm")] = yaw_axis
    result = P.retarget(vectors_from_directions(np.concatenate([first, second])))
    yaw = result.joint("LElbowYaw")
    assert result.held[1, j["LElbowYaw"]] and not result.held[0, j["LElbowYaw"]]
    assert yaw[1] == yaw[0]
    assert result.deviation_deg[1].max() < 0.6  # the 0.5 deg minimum elbow bend


def test_zero_vectors_hold_every_angle_of_their_chain():
    frames = np.concatenate([paper_pose(left_elbow=(1, -1, 0)), paper_pose()])
    frames[1, SKELETON.index("left_elbow")] = 0.0  # a degenerate frame
    result = P.retarget(frames)
    for name in ("LShoulderPitch", "LShoulderRoll", "LElbowYaw", "LElbowRoll"):
        assert result.joint(name)[1] == result.joint(name)[0]
        assert result.held[1, P.JOINT_NAMES.index(name)]
    assert np.isnan(result.deviation_deg[1, P.CHAINS.index("left_upper_arm")])


def test_mirrored_input_gives_mirrored_angles():
    angles = random_poses(50, seed=7)
    vectors = vectors_from_directions(P.forward_kinematics(angles))
    mirrored = vectors[:, SKELETON.mirror_indices] * [-1.0, 1.0, 1.0]  # paper x is left-right
    a, b = P.retarget(vectors), P.retarget(mirrored)
    for left, right in (("LShoulderPitch", "RShoulderPitch"),):
        assert np.allclose(a.joint(left), b.joint(right), atol=1e-6)
    for left, right in (("LShoulderRoll", "RShoulderRoll"), ("LElbowRoll", "RElbowRoll")):
        assert np.allclose(a.joint(left), -b.joint(right), atol=1e-6)
    assert np.allclose(a.joint("HipRoll"), -b.joint("HipRoll"), atol=1e-9)


def test_bad_vectors_are_refused_with_a_clear_error():
    with pytest.raises(InputError, match=r"shape \(T, 12, 3\)"):
        P.retarget(np.zeros((5, 36)))
    with pytest.raises(InputError, match="NaN"):
        P.retarget(np.full((2, 12, 3), np.nan))
    with pytest.raises(ConfigError):
        P.RetargetConfig(hold_tolerance_deg=-1)


def wave(n_frames: int = 100, hz: float = 2.0) -> np.ndarray:
    """A waving left forearm (upper arm out to the side) at `hz`."""
    t = np.arange(n_frames) / 25.0
    phase = 0.8 * np.sin(2 * np.pi * hz * t)
    frames = [paper_pose(left_elbow=(1, 0, 0.3), left_wrist=(np.sin(p), -0.3, np.cos(p)))
              for p in phase]
    return np.concatenate(frames)


def test_key_frames_keep_the_last_frame_and_error_grows_with_sparser_keys():
    assert P.key_frame_indices(25, 10).tolist() == [0, 10, 20, 24]
    assert P.key_frame_indices(21, 10).tolist() == [0, 10, 20]
    with pytest.raises(ConfigError):
        P.key_frame_indices(10, 0)
    result = P.retarget(wave())
    every = P.key_rate_error(result, 1)
    assert every.max_vs_full_rate < 1e-9
    errors = [P.key_rate_error(result, k) for k in (3, 5, 10)]
    assert errors[0].mean_vs_full_rate < errors[1].mean_vs_full_rate < errors[2].mean_vs_full_rate
    assert errors[2].max_vs_full_rate > 30.0  # a 2 Hz wave aliases badly at 1 key in 10


def test_interpolation_hits_the_keys_and_pchip_stays_within_them():
    keys = np.array([0.0, 1.0, 2.0])
    values = np.array([[0.0], [1.0], [1.0]])
    times = np.linspace(0, 2, 21)
    for method in P.INTERPOLATIONS:
        out = P.interpolate_angles(keys, values, times, method)
        assert np.allclose(out[[0, 10, 20], 0], [0, 1, 1])
        assert out.max() <= 1.0 + 1e-12  # no overshoot above the plateau
    with pytest.raises(ConfigError):
        P.interpolate_angles(keys, values, times, "cubic-ish")


def test_timeline_is_valid_json_for_angle_interpolation(tmp_path):
    result = P.retarget(wave(60))
    timeline = P.build_timeline(result.angles, P.TimelineConfig(key_every=5))
    P.validate_timeline(timeline, P.TimelineConfig(key_every=5))
    data = json.loads(timeline.write(tmp_path / "t.json").read_text())
    assert data["names"] == list(P.JOINT_NAMES)
    assert len(data["angleLists"]) == len(data["timeLists"]) == len(P.JOINT_NAMES)
    times = np.array(data["timeLists"][0])
    assert times[0] > 0 and (np.diff(times) > 0).all()
    assert len(times) == len(P.key_frame_indices(60, 5))
    assert P.Timeline.from_json(data) == timeline
    # the default lead-in lets the slowest joint cross its whole range within the speed limit
    config = P.TimelineConfig()
    hip = P.PEPPER_LIMITS["HipPitch"]
    assert config.first_key_s >= (hip.upper - hip.lower) / config.max_speed("HipPitch")


def test_timeline_speed_limits_a_jump_and_validation_names_each_problem():
    angles = np.tile([P.NEUTRAL_POSE[n] for n in P.JOINT_NAMES], (3, 1))
    j = P.JOINT_NAMES.index("HipPitch")
    angles[1:, j] = 1.0  # 1 rad in 0.04 s: far beyond HipPitch's 2.9 rad/s
    config = P.TimelineConfig(key_every=1)
    timeline = P.build_timeline(angles, config)
    assert "HipPitch" in timeline.speed_limited
    hip = np.array(timeline.angle_lists[j])
    assert (np.abs(np.diff(hip)) / 0.04 <= config.max_speed("HipPitch") + 1e-9).all()

    bad = P.Timeline(
        names=("HipPitch", "LShoulderRoll", "Tail"),
        angle_lists=((0.0, 2.0), (0.1, float("nan")), (0.0,)),
        time_lists=((1.0, 1.1), (1.0, 1.1), (1.0,)),
    )
    problems = P.timeline_problems(bad)
    assert any("HipPitch" in p and "outside" in p for p in problems)
    assert any("HipPitch" in p and "exceeds" in p for p in problems)
    assert any("LShoulderRoll" in p and "NaN" in p for p in problems)
    assert any("Tail" in p for p in problems)
    with pytest.raises(InvariantError, match="strictly increasing"):
        P.validate_timeline(P.Timeline(("HeadYaw",), ((0.0, 0.0),), ((1.0, 1.0),)))


def test_robot_without_qi_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "qi", None)  # import qi -> ImportError
    timeline = P.build_timeline(P.retarget(wave(10)).angles)
    with pytest.raises(P.RobotError, match=r"gesturebot\[robot\]"):
        P.NaoqiRobot("tcp://127.0.0.1:9559").play(timeline)


class _FakeSession:
    """Test double for qi.Session: records calls; `reachable` decides whether connect works."""

    reachable = True
    calls: list = []

    def connect(self, url):
        if not self.reachable:
            raise RuntimeError(f"Failed to connect to {url}")

    def service(self, name):
        assert name == "ALMotion"
        return types.SimpleNamespace(
            wakeUp=lambda: self.calls.append(("wakeUp",)),
            angleInterpolation=lambda *args: self.calls.append(("angleInterpolation", *args)),
        )


def test_robot_unreachable_and_playback_through_a_fake_qi(monkeypatch):
    monkeypatch.setitem(sys.modules, "qi", types.SimpleNamespace(Session=_FakeSession))
    timeline = P.build_timeline(P.retarget(wave(10)).angles)
    monkeypatch.setattr(_FakeSession, "reachable", False)
    with pytest.raises(P.RobotError, match="cannot reach the robot at tcp://10.0.0.9:9559"):
        P.NaoqiRobot("tcp://10.0.0.9:9559").play(timeline)
    monkeypatch.setattr(_FakeSession, "reachable", True)
    monkeypatch.setattr(_FakeSession, "calls", [])
    P.NaoqiRobot("tcp://10.0.0.9:9559").play(timeline)
    assert _FakeSession.calls[0] == ("wakeUp",)
    _, names, angle_lists, time_lists, absolute = _FakeSession.calls[1]
    assert names == list(timeline.names) and absolute is True
    assert angle_lists[0] == list(timeline.angle_lists[0])
    assert time_lists[0] == list(timeline.time_lists[0])


def test_pepper_keypoints_follow_the_fk_and_the_paper_frame():
    angles = random_poses(40, seed=11)
    points = P.pepper_keypoints(angles)
    assert points.shape == (40, 12, 3)
    assert np.allclose(points[:, SKELETON.index("belly")], 0.0)
    left, right = SKELETON.index("left_shoulder"), SKELETON.index("right_shoulder")
    directions = P.forward_kinematics(angles)  # base frame
    for chain, (a, b) in {"left_upper_arm": ("left_shoulder", "left_elbow"),
                          "left_forearm": ("left_elbow", "left_wrist"),
                          "right_forearm": ("right_elbow", "right_wrist")}.items():
        bone = points[:, SKELETON.index(b)] - points[:, SKELETON.index(a)]
        want = directions[:, P.CHAINS.index(chain)] @ P.PAPER_TO_PEPPER  # to the paper frame
        assert P.angle_between_deg(bone, want).max() < 1e-9
    upright = np.array([[P.NEUTRAL_POSE[n] for n in P.JOINT_NAMES]])
    neutral = P.pepper_keypoints(upright)[0]
    assert neutral[left, 0] > 0 > neutral[right, 0]  # the left shoulder towards paper +x
    assert neutral[SKELETON.index("left_wrist"), 2] < neutral[left, 2]  # arms hang down
    raised = upright.copy()
    raised[0, P.JOINT_NAMES.index("LShoulderPitch")] = -1.5
    assert P.pepper_keypoints(raised)[0, SKELETON.index("left_wrist"), 2] > neutral[left, 2]


def test_timeline_angles_pass_through_the_keys_from_time_zero():
    result = P.retarget(wave(40))
    timeline = P.build_timeline(result.angles, P.TimelineConfig(key_every=10))
    per_frame = P.timeline_angles(timeline, 40)
    keys = P.key_frame_indices(40, 10)
    assert np.allclose(per_frame[keys], np.array(timeline.angle_lists).T)


def test_retarget_without_the_deviation_report_gives_the_same_angles():
    rng = np.random.default_rng(3)
    vectors = rng.normal(0, 1, (5, 12, 3))
    full, fast = P.retarget(vectors), P.retarget(vectors, deviation=False)
    np.testing.assert_array_equal(full.angles, fast.angles)
    assert np.isnan(fast.deviation_deg).all() and np.isfinite(full.deviation_deg).any()
