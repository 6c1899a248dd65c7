"""The pose stage on a fake estimator: rows, roles, speaking, clip verdicts, reruns."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from storage_schemas import io
from storage_schemas.core.errors import InputError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import FPS, SKELETON
from tasks.pose.crowd import CrowdConfig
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


# --- a verdict for every video and clip -------------------------------------------------------

def _verdict(settings: Settings, video_id: str = "vid") -> dict:
    rows = io.read("video_poses", settings, show="show", video_id=video_id)
    assert rows.height == 1
    return rows.row(0, named=True)


def test_a_video_without_speech_gets_a_verdict(settings: Settings, tmp_path: Path) -> None:
    media = write_video(tmp_path / "quiet.mp4",
                        (np.zeros((72, 128, 3), np.uint8) for _ in range(50)), 25)
    register_video(settings, "show", "vid", media, [])  # the speaker stage found no turn
    result = run(settings)
    assert (result.verdict, result.clips_judged) == ("no speech", 0)
    row = _verdict(settings)
    assert row["verdict"] == "no speech" and "no speech turn" in row["detail"]
    assert row["n_frames"] == 50 and row["clips_judged"] == 0
    assert io.read("clip_poses", settings, show="show", video_id="vid").height == 0
    assert io.read("poses", settings, show="show", video_id="vid").height == 0


def test_a_video_whose_turns_were_all_dropped(settings: Settings, video: str) -> None:
    clips = read_clips(settings, "show", "vid").with_columns(
        pl.lit(False).alias("kept"), pl.lit("a third voice").alias("drop_reason"))
    io.write_partition("clips", clips, settings, show="show", video_id="vid")
    result = run(settings)
    assert result.verdict == "no candidate clip"
    assert _verdict(settings)["detail"] == "the speaker stage dropped all 3 clip(s): " \
                                           "3 'a third voice'"


def test_a_one_frame_video_is_too_short(settings: Settings, tmp_path: Path) -> None:
    media = write_video(tmp_path / "one.mp4", iter([np.zeros((72, 128, 3), np.uint8)]), 25)
    register_video(settings, "show", "vid", media, [(0.0, 0.04, "host")])
    result = run(settings)
    assert result.verdict == "too short" and result.frames_decoded == 0
    row = _verdict(settings)
    assert row["n_frames"] == 1 and "1 frame(s)" in row["detail"]
    verdicts = io.read("clip_poses", settings, show="show", video_id="vid")
    assert verdicts["drop_reason"].to_list() == ["too short"]


def test_a_clip_shorter_than_one_step_is_too_short(settings: Settings, video: str) -> None:
    register_video(settings, "show", "vid", Path(io.read("videos", settings, show="show")
                                                 ["media_path"][0]),
                   [(0.0, 2.0, "host"), (2.0, 2.2, "guest")])
    result = run(settings)
    assert result.verdict == "clips judged" and result.drop_reasons == {"too short": 1}


def test_an_unreadable_video_gets_a_verdict(settings: Settings, tmp_path: Path) -> None:
    from tasks.pose.decode import VideoDecodeError

    good = write_video(tmp_path / "good.mp4", (np.zeros((72, 128, 3), np.uint8) for _ in range(50)))
    register_video(settings, "show", "vid", good, [(0.0, 1.0, "host"), (1.0, 2.0, "guest")])
    good.write_bytes(b"this is not a video any more")  # corrupted after the download
    with pytest.raises(VideoDecodeError):
        estimate_video_poses("show", "vid", settings, CONFIG, "left", estimate=fake_estimate,
                             raise_unreadable=True)
    result = run(settings)
    assert result.verdict == "unreadable"
    row = _verdict(settings)
    assert "cannot open video" in row["detail"] and row["n_frames"] == 0
    verdicts = io.read("clip_poses", settings, show="show", video_id="vid")
    assert verdicts["drop_reason"].to_list() == ["unreadable", "unreadable"]


def test_one_undecodable_range_costs_only_its_clip(settings: Settings, video: str) -> None:
    from tests.tasks.pose.fakes import fake_estimate_failing_after

    result = estimate_video_poses("show", "vid", settings, CONFIG, "left",
                                  estimate=fake_estimate_failing_after)
    assert result.verdict == "clips judged"
    assert result.drop_reasons == {"not two people": 1, "unreadable": 1}  # c0002 has 1 person
    assert "1 of 3 clip(s) unreadable" in _verdict(settings)["detail"]


# --- more than two people ---------------------------------------------------------------------

def test_a_third_person_drops_the_clip_a_background_figure_does_not(settings: Settings,
                                                                   video: str) -> None:
    from tests.tasks.pose.fakes import fake_estimate_background, fake_estimate_crowd

    crowd = estimate_video_poses("show", "vid", settings, CONFIG, "left",
                                 estimate=fake_estimate_crowd)
    assert crowd.clips_kept == 0 and crowd.drop_reasons == {"more than two people": 3}
    small = estimate_video_poses("show", "vid", settings, CONFIG, "left",
                                 estimate=fake_estimate_background)
    assert small.clips_kept == 3, small.drop_reasons
    poses = io.read("poses", settings, show="show", video_id="vid")
    belly = SKELETON.index("belly")
    x = {role: np.stack(poses.filter(pl.col("role") == role)["keypoints_2d"].to_numpy())
         [:, 2 * belly] for role in ("host", "guest")}
    # the two big people are host and guest, never the figure between them
    assert np.allclose(x["host"], 0.25, atol=0.02) and np.allclose(x["guest"], 0.75, atol=0.02)


def test_the_counting_pass_drops_clips_with_a_third_person(settings: Settings,
                                                           video: str) -> None:
    """The tracking pass sees two people; the counting pass (every 5th frame) sees a third as
    big as them, or a small background figure, or a third walking on in the second clip."""
    from tests.tasks.pose.fakes import (
        fake_estimate_counted,
        fake_estimate_counted_background,
        fake_estimate_counted_late,
    )

    def reasons(estimate) -> list[str | None]:
        estimate_video_poses("show", "vid", settings, CONFIG, "left", estimate=estimate)
        return io.read("clip_poses", settings, show="show", video_id="vid").sort(
            "clip_id")["drop_reason"].to_list()

    assert reasons(fake_estimate_counted) == ["more than two people"] * 3
    assert reasons(fake_estimate_counted_background) == [None, None, "not two people"]
    # clip 1 spans frames 50-97: the third in frames 60-97, 8 of its 10 counted frames
    assert reasons(fake_estimate_counted_late) == [None, "more than two people",
                                                   "more than two people"]
    # without the counting pass the third goes unseen (the tracking pass looks for two)
    off = replace(CONFIG, crowd=CrowdConfig(enabled=False))
    estimate_video_poses("show", "vid", settings, off, "left", estimate=fake_estimate_counted)
    assert io.read("clip_poses", settings, show="show", video_id="vid").sort(
        "clip_id")["drop_reason"].to_list() == [None, None, "not two people"]


def test_the_mirrored_second_opinion_flags_where_it_disagrees(settings: Settings,
                                                              video: str) -> None:
    from tasks.pose.plausibility import PlausibilityConfig
    from tests.tasks.pose.fakes import MIRROR_OFF, fake_estimate_mirrored

    def implausible(config: PoseStageConfig) -> dict[str, list[int]]:
        estimate_video_poses("show", "vid", settings, config, "left",
                             estimate=fake_estimate_mirrored)
        poses = io.read("poses", settings, show="show", video_id="vid")
        return {role: sorted(poses.filter((pl.col("role") == role) & pl.col("implausible"))
                             ["frame"].to_list()) for role in ("host", "guest")}

    on = replace(CONFIG, plausibility=PlausibilityConfig(mirror_check=True))
    assert implausible(on) == {"host": list(MIRROR_OFF), "guest": []}
    # off by default: the stage runs no mirrored pass and flags nothing here
    assert implausible(CONFIG) == {"host": [], "guest": []}
