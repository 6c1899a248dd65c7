"""Decoding only a clip's frames at 25 fps: indices, nearest-frame resampling, seeking, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from storage_schemas.core.errors import InputError
from tasks.pose.decode import FrameRange, VideoDecodeError, probe_size, sample_frames
from tests.tasks.pose.media import write_video

STEP = 4  # grey level per source frame: a frame's brightness tells which source frame it is


def counting_video(path: Path, n: int, fps: int) -> Path:
    frames = (np.full((36, 64, 3), STEP * i, np.uint8) for i in range(n))
    return write_video(path, frames, fps)


def source_index(rgb: np.ndarray) -> int:
    return int(round(float(rgb.mean()) / STEP))


@pytest.fixture(scope="module")
def videos(tmp_path_factory: pytest.TempPathFactory) -> dict[int, Path]:
    folder = tmp_path_factory.mktemp("decode")
    return {fps: counting_video(folder / f"v{fps}.mp4", 60, fps) for fps in (25, 30, 20)}


def test_frame_range_of_a_time_span() -> None:
    assert FrameRange.of_span(0.0, 1.0) == FrameRange(0, 25)
    assert FrameRange.of_span(1.01, 2.0) == FrameRange(26, 50)  # instants inside [start, end)
    assert len(FrameRange.of_span(3.0, 3.0)) == 0
    assert FrameRange(0, 55).split(20) == [FrameRange(0, 20), FrameRange(20, 40),
                                           FrameRange(40, 55)]
    with pytest.raises(InputError):
        FrameRange(5, 2)


def test_25_fps_video_gives_its_own_frames(videos: dict[int, Path]) -> None:
    got = list(sample_frames(str(videos[25]), FrameRange(0, 60)))
    assert [k for k, _ in got] == list(range(60))
    assert [source_index(rgb) for _, rgb in got] == list(range(60))


def test_a_range_in_the_middle_matches_decoding_from_the_start(videos: dict[int, Path]) -> None:
    whole = dict(sample_frames(str(videos[25]), FrameRange(0, 60)))
    part = list(sample_frames(str(videos[25]), FrameRange(31, 47)))
    assert [k for k, _ in part] == list(range(31, 47))
    assert all(np.array_equal(rgb, whole[k]) for k, rgb in part)


def test_30_fps_is_resampled_to_the_nearest_source_frame(videos: dict[int, Path]) -> None:
    got = list(sample_frames(str(videos[30]), FrameRange(0, 50)))  # 60 frames = 2 s = 50 @25
    assert [k for k, _ in got] == list(range(50))
    assert [source_index(rgb) for _, rgb in got] == [round(k * 30 / 25) for k in range(50)]


def test_20_fps_repeats_frames(videos: dict[int, Path]) -> None:
    got = list(sample_frames(str(videos[20]), FrameRange(0, 75)))  # 3 s
    assert len(got) == 75
    expected = [min(59, int(np.floor(k * 20 / 25 + 0.5 - 1e-9))) for k in range(75)]
    assert [source_index(rgb) for _, rgb in got] == expected


def test_frames_past_the_end_are_not_yielded(videos: dict[int, Path]) -> None:
    got = [k for k, _ in sample_frames(str(videos[25]), FrameRange(55, 80))]
    assert got == list(range(55, 60))


def test_scaled_while_converting(tmp_path: Path) -> None:
    video = write_video(tmp_path / "wide.mp4",
                        (np.zeros((72, 128, 3), np.uint8) for _ in range(3)), 25)
    assert probe_size(str(video)) == (128, 72)
    _, rgb = next(iter(sample_frames(str(video), FrameRange(0, 1), max_width=64)))
    assert rgb.shape == (36, 64, 3)


def test_unreadable_video_raises_decode_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video at all")
    with pytest.raises(VideoDecodeError, match="bad.mp4"):
        list(sample_frames(str(bad), FrameRange(0, 5)))
    with pytest.raises(VideoDecodeError, match="missing.mp4"):
        probe_size(str(tmp_path / "missing.mp4"))
