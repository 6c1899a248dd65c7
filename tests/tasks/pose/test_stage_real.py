"""The pose stage with the real landmarker: a basketball2 video, a one-person clip, a Synth Show
episode checked against its ground truth, and the Prefect task's cache."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest

from storage_schemas import io
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import SKELETON
from tasks.pose.bundle import cache_dir
from tasks.pose.filters import ClipFilterConfig
from tasks.pose.stage import PoseStageConfig, estimate_poses, estimate_video_poses
from tests.tasks.pose.media import register_video, two_person_video

pytestmark = pytest.mark.slow

# basketball2's right-hand person is turned away from the camera with one arm hidden: real
# data that the default back-facing and arms rules drop (tested below); relaxed elsewhere.
LENIENT = PoseStageConfig(filters=ClipFilterConfig(max_back_facing_fraction=1.0,
                                                   max_arms_missing_fraction=1.0))


@pytest.fixture(scope="module")
def mixed_video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """4 s of basketball2 (two people), then 3 s of the astronaut (one person)."""
    return two_person_video(tmp_path_factory.mktemp("pose") / "mixed.mp4", 7.0,
                            one_person_from_s=4.0)


def host_left_in_every_frame(poses: pl.DataFrame) -> bool:
    belly = SKELETON.index("belly")
    x = {}
    for role in ("host", "guest"):
        rows = poses.filter(pl.col("role") == role).sort("clip_id", "frame")
        x[role] = np.stack(rows["keypoints_2d"].to_numpy())[:, 2 * belly]
    return bool((x["host"] < x["guest"]).all())


def test_two_people_kept_one_person_dropped(settings: Settings, mixed_video: Path) -> None:
    register_video(settings, "show", "mixed", mixed_video, [(0.0, 4.0, "guest"),
                                                            (4.0, 7.0, "host")])
    result = estimate_video_poses("show", "mixed", settings, LENIENT)
    clips = io.read("clip_poses", settings, show="show", video_id="mixed").sort("clip_id")
    assert clips["kept"].to_list() == [True, False]
    assert clips["drop_reason"].to_list() == [None, "not two people"]
    assert clips["two_person_fraction"][0] >= 0.9 and clips["two_person_fraction"][1] == 0.0
    poses = io.read("poses", settings, show="show", video_id="mixed")
    assert poses.height == 2 * result.frames_written == 2 * clips["n_frames"][0]
    assert host_left_in_every_frame(poses)
    speaking = poses.filter(pl.col("speaking"))["role"].unique().to_list()
    assert speaking == ["guest"]
    # metres in the paper's frame (z up): the head is above the belly for both people
    k3 = np.stack(poses["keypoints_3d"].to_numpy()).reshape(-1, 12, 3)
    assert (k3[:, SKELETON.index("head_top"), 2] > k3[:, SKELETON.index("belly"), 2]).all()


def test_default_rules_drop_the_turned_away_person(settings: Settings, mixed_video: Path) -> None:
    register_video(settings, "show", "mixed", mixed_video, [(0.0, 4.0, "host")])
    result = estimate_video_poses("show", "mixed", settings, PoseStageConfig())
    assert result.clips_kept == 0 and result.drop_reasons == {"back-facing": 1}


def test_prefect_task_is_cached(settings: Settings, tmp_path: Path, prefect_harness) -> None:
    video = two_person_video(tmp_path / "short.mp4", 1.6)
    register_video(settings, "show", "short", video, [(0.0, 1.6, "host")])
    first = estimate_poses("show", "short", settings, LENIENT, return_state=True)
    again = estimate_poses("show", "short", settings, LENIENT, return_state=True)
    assert first.is_completed() and again.name == "Cached"
    assert again.result().poses.fingerprint == first.result().poses.fingerprint
    # another config recomputes
    other = PoseStageConfig(filters=ClipFilterConfig(max_back_facing_fraction=1.0,
                                                     max_arms_missing_fraction=1.0,
                                                     min_two_person_fraction=0.5))
    assert estimate_poses("show", "short", settings, other, return_state=True).name != "Cached"


def synth_episode():
    """A 6 s Synth Show episode, rendered once per machine into the shared cache."""
    from tasks.sources.synth_show import SynthShowConfig, generate_episode

    config = SynthShowConfig(show="synth", n_episodes=1, min_duration_s=6.0,
                             max_duration_s=6.0, turn_min_s=1.5, turn_max_s=3.0)
    return generate_episode(config, 0, cache_dir() / "test-media", workers=2)


def bone_angles(ours: np.ndarray, truth: np.ndarray, parent: str, child: str) -> np.ndarray:
    """Angle (degrees) between a bone's direction in two (F, 12, 3) keypoint sets, per frame."""
    i, j = SKELETON.index(parent), SKELETON.index(child)
    u, v = ours[:, j] - ours[:, i], truth[:, j] - truth[:, i]
    cos = (u * v).sum(-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def test_synth_show_episode_against_ground_truth(settings: Settings) -> None:
    from tasks.gesture.normalize import rotate
    from tasks.sources.synth_show import read_truth
    from tasks.sources.synth_show.tables import clip_rows

    episode = synth_episode()
    truth = read_truth(episode.folder)
    register_video(settings, "synth", episode.video_id, episode.video)
    io.write_partition("clips", clip_rows(truth, "synth"), settings, show="synth",
                       video_id=episode.video_id)

    result = estimate_video_poses("synth", episode.video_id, settings, PoseStageConfig())
    clips = io.read("clips", settings, show="synth", video_id=episode.video_id)
    kept = clips.filter(pl.col("kept"))
    assert kept.height == clips.height == result.clips_kept, clips["drop_reason"].to_list()
    # exactly two people in >= 95% of the kept clips' frames
    expected = sum(int(n) for n in clip_frames(kept))
    assert result.frames_written >= 0.95 * expected
    poses = io.read("poses", settings, show="synth", video_id=episode.video_id)
    assert host_left_in_every_frame(poses)
    # 3D bone directions after the paper's rotation (eq. 1-2) against the generator's truth
    medians = {}
    for index, role in enumerate(("host", "guest")):
        rows = poses.filter(pl.col("role") == role).sort("frame")
        ours = np.stack(rows["keypoints_3d"].to_numpy()).reshape(-1, 12, 3)
        gt = truth.arrays["keypoints_3d"][rows["frame"].to_numpy(), index]
        ours_rot, _, _ = rotate(ours)
        gt_rot, _, _ = rotate(gt)
        for side in ("left", "right"):
            for parent, child in (("shoulder", "elbow"), ("elbow", "wrist")):
                medians[(role, side, child)] = bone_angles(
                    ours_rot, gt_rot, f"{side}_{parent}", f"{side}_{child}")
    overall = float(np.median(np.concatenate(list(medians.values()))))
    assert overall <= 20.0, {k: float(np.median(v)) for k, v in medians.items()}
    assert max(float(np.median(v)) for v in medians.values()) <= 30.0


def clip_frames(clips: pl.DataFrame) -> list[int]:
    from tasks.pose.decode import FrameRange

    return [len(FrameRange.of_span(s, e)) for s, e in
            zip(clips["start_s"].to_list(), clips["end_s"].to_list(), strict=True)]


def test_a_still_picture_is_dropped(settings: Settings, tmp_path: Path) -> None:
    from tasks.pose.decode import FrameRange, sample_frames
    from tests.tasks.pose.media import write_video

    # one frame of the Synth Show two-shot, held for 2 s (a freeze frame)
    _, frame = next(sample_frames(str(synth_episode().video), FrameRange(10, 11)))
    still = write_video(tmp_path / "still.mp4", (frame for _ in range(50)), 25)
    register_video(settings, "show", "still", still, [(0.0, 2.0, "host")])
    result = estimate_video_poses("show", "still", settings, PoseStageConfig())
    assert result.drop_reasons == {"still picture": 1}


def test_a_walk_on_third_person_drops_the_clips_it_is_in(settings: Settings) -> None:
    """The people-counting pass (tasks/pose/crowd.py) sees the Synth Show's walk-on guest, as
    big as the two, that the tracking pass (2 poses) cannot: clips it sits in are dropped as
    "more than two people", the clips before it walks on are not."""
    from tasks.pose.decode import FrameRange
    from tasks.sources.synth_show import SynthShowConfig, generate_episode, read_truth
    from tasks.sources.synth_show.tables import clip_rows

    config = SynthShowConfig(show="synth3", n_episodes=1, min_duration_s=8.0,
                             max_duration_s=8.0, turn_min_s=1.5, turn_max_s=3.0,
                             third_person=True)
    episode = generate_episode(config, 0, cache_dir() / "test-media", workers=2)
    truth = read_truth(episode.folder)
    register_video(settings, "synth3", episode.video_id, episode.video)
    io.write_partition("clips", clip_rows(truth, "synth3"), settings, show="synth3",
                       video_id=episode.video_id)
    estimate_video_poses("synth3", episode.video_id, settings, PoseStageConfig())
    verdicts = io.read("clip_poses", settings, show="synth3", video_id=episode.video_id)
    reason = dict(zip(verdicts["clip_id"].to_list(), verdicts["drop_reason"].to_list(),
                      strict=True))
    clips = io.read("clips", settings, show="synth3", video_id=episode.video_id)
    present = truth.arrays["third_present"]
    shares = {}
    for clip, start, end in zip(clips["clip_id"], clips["start_s"], clips["end_s"],
                                strict=True):
        span = FrameRange.of_span(start, end)
        shares[clip] = float(present[span.first:min(span.stop, len(present))].mean())
    with_third = [c for c, s in shares.items() if s > 0.5]
    without = [c for c, s in shares.items() if s == 0]
    assert with_third and without, shares
    assert all(reason[c] == "more than two people" for c in with_third), (shares, reason)
    assert not any(reason[c] == "more than two people" for c in without), (shares, reason)
