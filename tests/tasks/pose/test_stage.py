"""The pose stage on a fake estimator: rows, roles, speaking, clip verdicts, reruns."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest

from storage_schemas import io
from storage_schemas.core.errors import InputError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import FPS, SKELETON
from tasks.pose.filters import ClipFilterConfig
from tasks.pose.stage import (
    PoseStageConfig,
    estimate_video_poses,
    read_clips,
)
from tests.tasks.pose.fakes import fake_estimate
from tests.tasks.pose.media import register_video, write_video

CONFIG = PoseStageConfig(workers=1)


@pytest.fixture
def video(settings: Settings, tmp_path: Path) -> str:
    media = write_video(tmp_path / "tiny.mp4",
                        (np.zeros((360, 640, 3), np.uint8) for _ in range(200)), 25)
    # clip 2 is one person only (the fake has one person from frame 100 = 4 s on)
    register_video(settings, "show", "vid", media,
                   [(0.0, 2.0, "host"), (2.0, 3.9, "guest"), (4.0, 8.0, "host")])
    return "vid"


def run(settings: Settings, config: PoseStageConfig = CONFIG, host_side: str = "left"):
    return estimate_video_poses("show", "vid", settings, config, host_side,  # type: ignore[arg-type]
                                estimate=fake_estimate)


def test_poses_rows_and_clip_verdicts(settings: Settings, video: str) -> None:
    result = run(settings)
    assert result.clips_judged == 3 and result.clips_kept == 2
    assert result.drop_reasons == {"not two people": 1}
    verdicts = io.read("clip_poses", settings, show="show", video_id="vid").sort("clip_id")
    assert verdicts["kept"].to_list() == [True, True, False]
    assert verdicts["drop_reason"].to_list() == [None, None, "not two people"]
    assert verdicts["n_frames"].to_list() == [50, 48, 0]
    assert verdicts["two_person_fraction"].to_list() == [1.0, 1.0, 0.0]
    assert result.clip_poses.rows == 3
    # `clips` is the speaker stage's: the pose stage never rewrites it
    assert io.read("clips", settings, show="show", video_id="vid")["kept"].all()

    poses = io.read("poses", settings, show="show", video_id="vid")
    assert poses.height == 2 * (50 + 48) == 2 * result.frames_written
    assert set(poses["source"]) == {"mediapipe"}
    first = poses.filter(pl.col("clip_id") == "vid-c0000")
    assert first.filter(pl.col("role") == "host")["frame"].to_list() == list(range(50))
    assert np.allclose(first["time_s"].to_numpy(), first["frame"].to_numpy() / FPS)
    # speaking = the role that is the clip's speaker
    speaking = poses.group_by("clip_id", "role").agg(pl.col("speaking").all()).sort("clip_id",
                                                                                   "role")
    assert speaking.filter(pl.col("speaking"))["role"].to_list() == ["host", "guest"]
    # the host is the left person: its 2D belly x < the guest's in every frame
    belly = SKELETON.index("belly")
    x = {role: np.stack(poses.filter(pl.col("role") == role)["keypoints_2d"].to_numpy())
         [:, 2 * belly] for role in ("host", "guest")}
    assert (x["host"] < x["guest"]).all()
    assert poses["track_id"].n_unique() == 2 and not poses["swap_repaired"].any()


def test_host_on_the_right(settings: Settings, video: str) -> None:
    run(settings, host_side="right")
    poses = io.read("poses", settings, show="show", video_id="vid")
    belly = SKELETON.index("belly")
    x = {role: np.stack(poses.filter(pl.col("role") == role)["keypoints_2d"].to_numpy())
         [:, 2 * belly] for role in ("host", "guest")}
    assert (x["host"] > x["guest"]).all()


def test_rerun_judges_what_the_speaker_stage_kept(settings: Settings, video: str) -> None:
    run(settings)
    clips = read_clips(settings, "show", "vid")
    clips_version = io.table_version("clips", settings)
    upstream = clips.with_columns(
        pl.when(pl.col("clip_index") == 1).then(False).otherwise(pl.col("kept")).alias("kept"),
        pl.when(pl.col("clip_index") == 1).then(pl.lit("low speaker confidence"))
        .otherwise(pl.col("drop_reason")).alias("drop_reason"))
    io.write_partition("clips", upstream, settings, show="show", video_id="vid")
    run(settings)
    verdicts = io.read("clip_poses", settings, show="show", video_id="vid").sort("clip_id")
    assert verdicts["clip_id"].to_list() == ["vid-c0000", "vid-c0002"]  # c0001: not a candidate
    assert io.table_version("clips", settings) == clips_version + 1  # only our rewrite above
    # a stricter rule on a rerun drops the clips kept before, and their poses go too
    strict = PoseStageConfig(workers=1, filters=ClipFilterConfig(min_shoulder_width_px=100))
    result = run(settings, strict)
    assert result.clips_kept == 0 and result.poses.rows == 0
    assert io.read("poses", settings, show="show", video_id="vid").height == 0
    assert io.read("clip_poses", settings, show="show", video_id="vid").sort("clip_id")[
        "drop_reason"].to_list() == ["person too small", "not two people"]


def test_missing_inputs_say_what_to_do(settings: Settings) -> None:
    with pytest.raises(InputError, match="ingest it first"):
        run(settings)


def test_only_decode_errors_are_retried() -> None:
    from prefect.states import Failed

    from tasks.pose.decode import VideoDecodeError
    from tasks.pose.stage import _retry_on_decode_error

    assert _retry_on_decode_error(None, None, Failed(data=VideoDecodeError("truncated")))
    assert not _retry_on_decode_error(None, None, Failed(data=InputError("no clips")))
