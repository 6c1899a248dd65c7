"""The normalize_poses stage on real Parquet: poses -> normalization_stats + poses_normalized."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
from prefect import flow

from flows.runtime import flow_environment
from storage_schemas import io
from storage_schemas.core.errors import InputError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import FRAME_DIM, N_KEYPOINTS, SKELETON
from tasks.core.splits import split_of
from tasks.gesture.normalize import (
    METHODS,
    Flag,
    compute_global_stats,
    normalize_poses,
    normalize_show,
    rotate,
    vectors_to_coordinates,
)

SHOW = "synth"
TRAIN = ("ep-000", "ep-001")
HELD_OUT = "ep-006"  # val
NAN_FRAME, LOW_VIS_FRAME = 3, 5


def _base_pose() -> np.ndarray:
    """A person facing the camera (paper frame), built from directions and default lengths."""
    directions = {
        "chest": (0, 0, 1), "neck": (0, 0, 1), "head_top": (0, 0, 1),
        "left_shoulder": (1, 0, 0.2), "left_elbow": (0.2, 0, -1), "left_wrist": (0.3, -0.6, -0.6),
        "right_shoulder": (-1, 0, 0.2), "right_elbow": (-0.2, 0, -1),
        "right_wrist": (-0.3, -0.6, -0.6), "left_hip": (0.4, 0, -1), "right_hip": (-0.4, 0, -1),
    }
    V = np.array([directions.get(n, (0, 0, 0)) for n in SKELETON.names], dtype=np.float64)
    return vectors_to_coordinates(V)


def poses_rows(video_id: str, n_frames: int = 12, seed: int = 0, scale: float = 1.0
               ) -> pl.DataFrame:
    """Two roles over one clip; host frame NAN_FRAME has a NaN, LOW_VIS_FRAME a hidden wrist."""
    rng = np.random.default_rng(seed)
    rows = []
    for role, offset in (("host", -0.8), ("guest", 0.8)):
        angle = rng.uniform(-0.6, 0.6)
        c, s = np.cos(angle), np.sin(angle)
        turn = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        K = scale * (_base_pose() + rng.normal(scale=0.03, size=(n_frames, N_KEYPOINTS, 3)))
        K = K @ turn.T + [offset, 2.0, 0.0]
        vis = np.ones((n_frames, N_KEYPOINTS))
        if role == "host":
            K[NAN_FRAME, SKELETON.index("left_wrist"), 0] = np.nan
            vis[LOW_VIS_FRAME, SKELETON.index("right_wrist")] = 0.1
        for frame in range(n_frames):
            rows.append({
                "show": SHOW, "video_id": video_id, "clip_id": f"{video_id}-c0",
                "frame": frame, "time_s": frame / 25.0, "role": role, "track_id": 0, "shot": 0,
                "panel": "full",
                "speaking": role == "host", "keypoints_2d": [0.5] * (2 * N_KEYPOINTS),
                "keypoints_3d": K[frame].reshape(-1).tolist(),
                "visibility": vis[frame].tolist(), "swap_repaired": False, "implausible": False,
                "source": "ground_truth",
            })
    return pl.DataFrame(rows)


def write_poses(settings: Settings, video_id: str, **kwargs) -> None:
    io.write_partition("poses", poses_rows(video_id, **kwargs), settings, show=SHOW,
                       video_id=video_id)


@pytest.fixture
def show(settings: Settings) -> Settings:
    assert [split_of(v) for v in TRAIN] == ["train", "train"] and split_of(HELD_OUT) == "val"
    for seed, video_id in enumerate((*TRAIN, HELD_OUT)):
        write_poses(settings, video_id, seed=seed, scale=1.5 if video_id == HELD_OUT else 1.0)
    return settings


def _features(df: pl.DataFrame) -> np.ndarray:
    return df.get_column("features").to_numpy().reshape(-1, N_KEYPOINTS, 3)


def test_stage_writes_three_methods_and_training_stats(show: Settings) -> None:
    result = normalize_show(SHOW, show)
    assert result.videos == (*TRAIN, HELD_OUT) and result.train_videos == TRAIN

    stats = io.read("normalization_stats", show)
    assert stats.height == 1
    row = stats.row(0, named=True)
    assert row["stats_id"] == result.stats_id and row["split"] == "train"
    assert row["n_videos"] == 2
    # statistics over the valid rotated frames of the TRAINING videos only
    train = pl.concat([io.read("poses", show, video_id=v) for v in TRAIN])
    K = train.get_column("keypoints_3d").to_numpy().reshape(-1, N_KEYPOINTS, 3)
    K_rot, _, flags = rotate(K.astype(np.float32))
    valid = flags == 0
    valid &= train.get_column("visibility").to_numpy().min(axis=1) >= 0.5
    expected = compute_global_stats(K_rot, valid)
    np.testing.assert_allclose(row["k_min"], expected.k_min)
    np.testing.assert_allclose(row["k_max"], expected.k_max)
    assert row["n_frames"] == int(valid.sum())

    out = io.read("poses_normalized", show)
    assert out.group_by("method").len().sort("method").get_column("len").to_list() == [72] * 3
    for method in METHODS:
        part = out.filter(pl.col("method") == method)
        ok = part.filter(pl.col("valid"))
        F = _features(ok)
        if method == "individual":
            assert F.min() >= 0 and F.max() <= 1
        if method == "vector":
            norms = np.linalg.norm(F, axis=-1)
            np.testing.assert_allclose(norms[:, 1:], 1.0, atol=1e-5)
            np.testing.assert_array_equal(norms[:, SKELETON.index("belly")], 0.0)
        if method == "global":
            train_ok = _features(ok.filter(pl.col("video_id").is_in(TRAIN)))
            assert train_ok.min() >= 0 and train_ok.max() <= 1
            held_out = _features(ok.filter(pl.col("video_id") == HELD_OUT))
            assert held_out.max() > 1 or held_out.min() < 0  # a bigger person: not clipped
            assert part.get_column("stats_id").unique().to_list() == [result.stats_id]
        else:
            assert part.get_column("stats_id").null_count() == part.height
        host = part.filter((pl.col("role") == "host") & (pl.col("video_id") == TRAIN[0]))
        by_frame = dict(zip(host.get_column("frame"), host.get_column("flags"), strict=True))
        assert by_frame[NAN_FRAME] == Flag.NON_FINITE
        assert by_frame[LOW_VIS_FRAME] == Flag.LOW_VISIBILITY
        nan_row = host.filter(pl.col("frame") == NAN_FRAME)
        assert nan_row.get_column("features").to_numpy().tolist() == [[0.0] * FRAME_DIM]
        assert not nan_row.get_column("valid").item()
        assert np.isfinite(part.get_column("features").to_numpy()).all()
    assert result.invalid_frames == 2 * 3  # NaN + low visibility frame in each video's host


def test_held_out_video_does_not_move_the_stats(show: Settings) -> None:
    first = normalize_show(SHOW, show)
    write_poses(show, HELD_OUT, seed=9, scale=3.0)
    second = normalize_show(SHOW, show)
    assert second.stats == first.stats and second.stats_id == first.stats_id
    write_poses(show, TRAIN[1], seed=9, scale=3.0)
    third = normalize_show(SHOW, show)
    assert third.stats_id != first.stats_id and third.stats != first.stats


def test_withdrawn_video_loses_its_normalized_partitions(show: Settings) -> None:
    normalize_show(SHOW, show)
    io.delete_partition("poses", show, show=SHOW, video_id=HELD_OUT)
    normalize_show(SHOW, show)
    remaining = io.read("poses_normalized", show).get_column("video_id").unique().sort()
    assert remaining.to_list() == list(TRAIN)


def test_show_without_training_video_is_an_error(settings: Settings) -> None:
    write_poses(settings, HELD_OUT)
    with pytest.raises(InputError, match="training split"):
        normalize_show(SHOW, settings)
    with pytest.raises(InputError, match="run the pose stage"):
        normalize_show("empty-show", settings)


@flow
def _normalize_flow(settings: Settings) -> str:
    return normalize_poses(SHOW, settings, return_state=True).name


def test_task_is_cached_until_poses_change(prefect_harness, show: Settings) -> None:
    with flow_environment(show):
        first = _normalize_flow(show)
        again = _normalize_flow(show)
        write_poses(show, HELD_OUT, seed=5)
        changed = _normalize_flow(show)
    assert (first, again, changed) == ("Completed", "Cached", "Completed")


def test_an_implausible_pose_row_is_never_valid() -> None:
    import polars as pl

    from tasks.gesture.normalize import Flag, implausible_flags

    rows = pl.DataFrame({"implausible": [False, True, None]})
    assert implausible_flags(rows).tolist() == [0, int(Flag.IMPLAUSIBLE), 0]
    assert implausible_flags(pl.DataFrame({"x": [1, 2]})).tolist() == [0, 0]
