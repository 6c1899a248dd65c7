"""Camera cuts: PySceneDetect on real frames, shots per frame, tracks and windows never across."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest

from storage_schemas import io
from storage_schemas.core.settings import Settings
from tasks.learning.samples import split_at_shots
from tasks.pose.batch import RangeJob, colour_thumbnail, estimate_range
from tasks.pose.bundle import ensure_pose_bundle
from tasks.pose.decode import FrameRange
from tasks.pose.estimator import EstimatorConfig
from tasks.pose.shots import CutDetector, ShotConfig, shot_index, shot_runs
from tasks.pose.stage import PoseStageConfig, estimate_video_poses
from tests.tasks.pose.fakes import fake_estimate_with_cuts
from tests.tasks.pose.media import astronaut_frame, basketball_frame, register_video, write_video

# a two-shot, a close-up of one person, the two-shot again (real photos in motion)
CUT_FRAMES = (25, 45)


def _cut_video(path: Path, n: int = 70) -> Path:
    def frames():
        for i in range(n):
            close_up = CUT_FRAMES[0] <= i < CUT_FRAMES[1]
            yield (astronaut_frame if close_up else basketball_frame)(i, 320, 180)
    return write_video(path, frames())


def test_shot_index_and_runs() -> None:
    frames = np.arange(10, 20)
    shot = shot_index(frames, np.array([10, 13, 13, 17, 30]))  # a cut at the first frame: none
    assert shot.tolist() == [0, 0, 0, 1, 1, 1, 1, 2, 2, 2]
    assert shot_runs(shot) == [(0, 3), (3, 7), (7, 10)]
    assert shot_runs(np.zeros(0, np.int32)) == []


def test_pyscenedetect_finds_the_cuts_of_real_frames() -> None:
    detector = CutDetector(ShotConfig())
    for i in range(70):
        close_up = CUT_FRAMES[0] <= i < CUT_FRAMES[1]
        detector.add(i, colour_thumbnail((astronaut_frame if close_up else basketball_frame)(
            i, 640, 360)))
    assert detector.finish() == list(CUT_FRAMES)  # motion inside a shot is no cut


def test_a_range_finds_a_cut_at_its_first_frame(tmp_path: Path) -> None:
    media = _cut_video(tmp_path / "cuts.mp4")
    model = str(ensure_pose_bundle())
    job = RangeJob(str(media), FrameRange(CUT_FRAMES[0], 60), EstimatorConfig(), model)
    result = estimate_range(job)
    assert result.frames.tolist() == list(range(CUT_FRAMES[0], 60))  # the lead-in not estimated
    assert result.cuts.tolist() == list(CUT_FRAMES)
    off = estimate_range(RangeJob(str(media), job.frames, EstimatorConfig(), model,
                                  ShotConfig(detect_cuts=False)))
    assert off.cuts.tolist() == []


@pytest.fixture
def video(settings: Settings, tmp_path: Path) -> str:
    media = write_video(tmp_path / "tiny.mp4",
                        (np.zeros((360, 640, 3), np.uint8) for _ in range(100)), 25)
    register_video(settings, "show", "vid", media, [(0.0, 2.0, "host"), (2.0, 3.9, "guest")])
    return "vid"


def test_tracks_and_frames_never_straddle_a_cut(settings: Settings, video: str) -> None:
    result = estimate_video_poses("show", "vid", settings, PoseStageConfig(workers=1), "left",
                                  estimate=fake_estimate_with_cuts)
    assert result.clips_kept == 2
    verdicts = io.read("clip_poses", settings, show="show", video_id="vid").sort("clip_id")
    # clip 0 (frames 0-49): shots [0, 30) and [30, 45) used, [45, 50) too short (5 frames)
    assert verdicts["n_shots"].to_list() == [2, 1]
    assert verdicts["short_shot_frames"].to_list() == [5, 0]
    assert verdicts["n_frames"].to_list() == [45, 48]
    assert verdicts["two_person_fraction"].to_list() == [1.0, 1.0]
    poses = io.read("poses", settings, show="show", video_id="vid").filter(
        pl.col("clip_id") == "vid-c0000")
    for role in ("host", "guest"):
        mine = poses.filter(pl.col("role") == role).sort("frame")
        assert mine["frame"].to_list() == list(range(45))
        shots = mine["shot"].to_numpy()
        assert (shots[:30] == 0).all() and (shots[30:] == 1).all()
        tracks = mine["track_id"].to_numpy()
        # a fresh identity after the cut: no track crosses it
        assert len(set(tracks[:30])) == 1 and len(set(tracks[30:])) == 1
        assert tracks[0] != tracks[30]


def test_sample_runs_are_cut_at_shot_changes() -> None:
    shot = np.array([0] * 5 + [1] * 5 + [2] * 5)
    assert split_at_shots([(0, 15)], shot) == [(0, 5), (5, 10), (10, 15)]
    assert split_at_shots([(2, 7), (11, 13)], shot) == [(2, 5), (5, 7), (11, 13)]
    assert split_at_shots([(0, 15)], None) == [(0, 15)]
