"""Shot layouts: the seam of a split screen (real photos), panels mapped back, close-ups left
out and dropped with their reason (fake estimator)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import polars as pl
import pytest

from storage_schemas import io
from storage_schemas.core.settings import Settings
from tasks.pose.batch import thumbnail
from tasks.pose.estimator import Detections
from tasks.pose.filters import ClipFilterConfig
from tasks.pose.layout import (
    FULL,
    INSET,
    LEFT,
    RIGHT,
    LayoutConfig,
    SeamConfig,
    find_inset,
    find_seam,
    is_close_up,
    panel_bounds,
)
from tasks.pose.stage import PoseStageConfig, estimate_video_poses
from tests.tasks.pose.fakes import (
    CLOSE_UP,
    fake_estimate_inset,
    fake_estimate_split,
    fake_estimate_with_close_up,
    frame,
    person,
)
from tests.tasks.pose.media import astronaut_frame, basketball_frame, register_video, write_video
from tests.tasks.pose.test_stage_real import host_left_in_every_frame


def _split(i: int, seam_x: int = 300) -> np.ndarray:
    """A remote interview: the astronaut's camera left of `seam_x`, basketball2 right of it."""
    left = cv2.resize(astronaut_frame(i, 640, 360)[:, 140:500], (seam_x, 360))
    right = cv2.resize(basketball_frame(i, 640, 360)[:, 320:], (640 - seam_x, 360))
    return np.concatenate([left, right], axis=1)


def test_the_seam_of_a_split_screen_is_found() -> None:
    thumbs = np.stack([thumbnail(_split(i)) for i in range(0, 40, 4)])
    seam = find_seam(thumbs)
    assert seam is not None and abs(seam - 300 / 640) < 2 / 160


def test_a_two_shot_has_no_seam() -> None:
    assert find_seam(np.stack([thumbnail(basketball_frame(i, 640, 360))
                               for i in range(0, 40, 4)])) is None
    assert find_seam(np.stack([thumbnail(astronaut_frame(i, 640, 360))
                               for i in range(0, 40, 4)])) is None


def test_panel_landmarks_map_back_to_the_full_frame() -> None:
    lm, world, vis = person(0.5, width=0.2)
    found = frame((lm, world, vis)).in_frame(320, 640, 640, RIGHT)
    assert found.panels.tolist() == [RIGHT]
    assert np.allclose(found.landmarks[0, :, 0], 0.5 + lm[:, 0] / 2)
    assert np.allclose(found.landmarks[0, :, 1], lm[:, 1])  # rows are the full frame's
    assert np.array_equal(found.world[0], world)  # 3D is per person: unchanged
    assert panel_bounds(640, 0.5) == ((0, 320), (320, 640))
    both = Detections.joined([frame(person(0.5)).in_frame(0, 320, 640, LEFT), found])
    assert both.count == 2 and both.panels.tolist() == [LEFT, RIGHT]
    assert both.take([1]).panels.tolist() == [RIGHT]


def test_a_close_up_is_one_big_person_in_most_frames() -> None:
    config = LayoutConfig()
    big, small = np.array([0.35]), np.array([0.1])
    assert is_close_up([big] * 6 + [np.zeros(0)] * 4, config)
    assert not is_close_up([small] * 10, config)  # one person, far: a two-shot missing one
    assert not is_close_up([np.array([0.35, 0.3])] * 10, config)  # two people
    assert not is_close_up([], config)


@pytest.fixture
def video(settings: Settings, tmp_path: Path) -> str:
    media = write_video(tmp_path / "tiny.mp4",
                        (np.zeros((360, 640, 3), np.uint8) for _ in range(100)), 25)
    # clip 0 (frames 0-49) holds the close-up [30, 60) in part, clip 1 (frames 50-97) less
    register_video(settings, "show", "vid", media,
                   [(0.0, 2.0, "host"), (2.4, 3.9, "guest"), (1.2, 2.4, "host")])
    return "vid"


def test_close_ups_are_left_out_and_a_clip_of_only_that_is_dropped_saying_so(
        settings: Settings, video: str) -> None:
    estimate_video_poses("show", "vid", settings, PoseStageConfig(workers=1), "left",
                         estimate=fake_estimate_with_close_up)
    verdicts = io.read("clip_poses", settings, show="show", video_id="vid").sort("clip_id")
    by_clip = {r["clip_id"]: r for r in verdicts.to_dicts()}
    first, second, inside = by_clip["vid-c0000"], by_clip["vid-c0001"], by_clip["vid-c0002"]
    assert first["kept"] and first["layout"] == "two-shot+close-up"
    assert first["closeup_frames"] == 20 and first["n_frames"] == 30
    assert second["kept"] and second["layout"] == "two-shot"  # starts at the cut back (60)
    assert not inside["kept"] and inside["drop_reason"] == "close-up of one person"
    assert inside["layout"] == "close-up" and inside["closeup_frames"] == 30
    poses = io.read("poses", settings, show="show", video_id="vid")
    assert not poses.filter(pl.col("frame").is_between(*CLOSE_UP, closed="left")).height
    assert set(poses["panel"].to_list()) == {"full"}


def test_a_split_screen_is_written_with_its_panels(settings: Settings, video: str) -> None:
    estimate_video_poses("show", "vid", settings, PoseStageConfig(workers=1), "left",
                         estimate=fake_estimate_split)
    verdicts = io.read("clip_poses", settings, show="show", video_id="vid")
    assert verdicts["kept"].all() and set(verdicts["layout"]) == {"split screen"}
    poses = io.read("poses", settings, show="show", video_id="vid")
    panels = poses.group_by("role").agg(pl.col("panel").unique())
    assert {r["role"]: r["panel"] for r in panels.to_dicts()} == {"host": ["left"],
                                                                  "guest": ["right"]}


@pytest.mark.slow
def test_a_real_split_screen_keeps_both_people_where_the_full_frame_loses_one(
        settings: Settings, tmp_path: Path) -> None:
    """The astronaut in the left panel, basketball2's facing person in the right one."""
    def frames():
        for i in range(75):
            left = cv2.resize(astronaut_frame(i, 640, 360)[:, 140:500], (320, 360))
            right = cv2.resize(basketball_frame(i, 640, 360)[:, 0:320], (320, 360))
            yield np.concatenate([left, right], axis=1)

    media = write_video(tmp_path / "split.mp4", frames())
    register_video(settings, "show", "split", media, [(0.0, 3.0, "host")])
    lenient = ClipFilterConfig(max_back_facing_fraction=1.0, max_arms_missing_fraction=1.0)
    found = {}
    for detect in (False, True):
        config = PoseStageConfig(filters=lenient, layout=LayoutConfig(detect=detect), workers=1)
        estimate_video_poses("show", "split", settings, config)
        found[detect] = io.read("clip_poses", settings, show="show", video_id="split").row(
            0, named=True)
    assert found[True]["kept"] and found[True]["layout"] == "split screen"
    assert found[True]["two_person_fraction"] >= 0.95
    # the full-frame detector on the same video (the baseline this replaces)
    assert found[False]["two_person_fraction"] < found[True]["two_person_fraction"]
    poses = io.read("poses", settings, show="show", video_id="split")
    assert dict(poses.group_by("role").agg(pl.col("panel").first()).iter_rows()) == {
        "host": "left", "guest": "right"}
    assert host_left_in_every_frame(poses)


class _PanelEstimator:
    """A PoseEstimator that finds one person in the middle of whatever picture it is given."""

    def __init__(self) -> None:
        self.sizes: list[tuple[int, int]] = []

    def estimate(self, rgb: np.ndarray, timestamp_ms: int) -> Detections:
        self.sizes.append(rgb.shape[:2])
        return frame(person(0.5))

    def close(self) -> None: ...

    def __enter__(self) -> _PanelEstimator:
        return self

    def __exit__(self, *_: object) -> None: ...


def test_each_panel_gets_its_own_estimator_and_its_people_map_back(tmp_path: Path) -> None:
    from tasks.pose.batch import RangeJob, estimate_panels, split_pieces
    from tasks.pose.decode import FrameRange
    from tasks.pose.estimator import EstimatorConfig

    media = write_video(tmp_path / "v.mp4", (_split(i) for i in range(12)))
    job = RangeJob(str(media), FrameRange(0, 12), EstimatorConfig(), "unused")
    made: list[_PanelEstimator] = []

    def open_estimator() -> _PanelEstimator:
        made.append(_PanelEstimator())
        return made[-1]

    found = estimate_panels(job, 2, 10, 300 / 640, open_estimator)
    assert sorted(found) == list(range(2, 10)) and len(made) == 2
    assert made[0].sizes[0] == (360, 300) and made[1].sizes[0] == (360, 340)
    people = found[5]
    assert people.panels.tolist() == [LEFT, RIGHT]
    assert np.allclose(people.landmarks[:, 0, 0], [150 / 640, (300 + 170) / 640], atol=1e-6)
    # a piece is split screen when its thumbnails show the seam; the cut splits the range
    thumbs = np.stack([thumbnail(_split(4 * i)) for i in range(12)])  # the photos' motion
    # (these two photos meet in a weak seam: some rows of both are the same grey)
    lenient = LayoutConfig(seam=SeamConfig(min_rows=0.6))
    pieces = split_pieces(np.arange(12), np.array([6]), thumbs, lenient)
    assert [(a, b) for a, b, _ in pieces] == [(0, 6), (6, 12)]
    plain = np.stack([thumbnail(basketball_frame(i, 640, 360)) for i in range(12)])
    assert split_pieces(np.arange(12), np.zeros(0), plain, LayoutConfig()) == []


def _pip(i: int, corner: str) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """basketball2 in motion with the astronaut in a 160 px inset in `corner` (e.g. 'br')."""
    base = basketball_frame(i, 640, 360).copy()
    inset = cv2.resize(astronaut_frame(i, 640, 360)[:, 140:500], (160, 160))
    y = 360 - 160 - 16 if corner[0] == "b" else 16
    x = 640 - 160 - 16 if corner[1] == "r" else 16
    base[y:y + 160, x:x + 160] = inset
    return base, (x / 640, y / 360, (x + 160) / 640, (y + 160) / 360)


@pytest.mark.parametrize("corner", ["br", "bl", "tr", "tl"])
def test_a_picture_in_picture_inset_is_found_in_any_corner(corner: str) -> None:
    thumbs = np.stack([thumbnail(_pip(i, corner)[0]) for i in range(0, 40, 4)])
    box = find_inset(thumbs)
    truth = _pip(0, corner)[1]
    assert box is not None
    # the inner edges are exact (to a thumbnail pixel); the outer ones run to the frame's edge
    inner_x = truth[0] if corner[1] == "r" else truth[2]
    inner_y = truth[1] if corner[0] == "b" else truth[3]
    assert abs((box[0] if corner[1] == "r" else box[2]) - inner_x) <= 2 / 160
    assert abs((box[1] if corner[0] == "b" else box[3]) - inner_y) <= 2 / 90
    assert find_seam(thumbs) is None


def test_no_inset_in_a_two_shot_or_a_split_screen() -> None:
    for make in (lambda i: basketball_frame(i, 640, 360), lambda i: astronaut_frame(i, 640, 360),
                 _split):
        assert find_inset(np.stack([thumbnail(make(i)) for i in range(0, 40, 4)])) is None


def test_the_inset_and_the_frame_around_it_get_their_own_estimators(tmp_path: Path) -> None:
    from tasks.pose.batch import RangeJob, estimate_inset
    from tasks.pose.decode import FrameRange
    from tasks.pose.estimator import EstimatorConfig

    media = write_video(tmp_path / "pip.mp4", (_pip(i, "br")[0] for i in range(8)))
    job = RangeJob(str(media), FrameRange(0, 8), EstimatorConfig(), "unused")
    made: list[_PanelEstimator] = []

    def open_estimator() -> _PanelEstimator:
        made.append(_PanelEstimator())
        return made[-1]

    found = estimate_inset(job, 0, 8, (0.75, 0.5, 1.0, 1.0), open_estimator)
    assert len(found) == 8 and made[0].sizes[0] == (360, 640) and made[1].sizes[0] == (180, 160)
    people = found[3]
    assert people.panels.tolist() == [FULL, INSET]
    # the inset's person (centre of the inset) lands at the inset's centre in the frame
    centre = people.landmarks[1].mean(axis=0)
    assert abs(centre[0] - 0.875) < 0.02 and abs(centre[1] - 0.75) < 0.05


def test_a_picture_in_picture_is_written_with_its_panels(settings: Settings, video: str) -> None:
    estimate_video_poses("show", "vid", settings, PoseStageConfig(workers=1), "left",
                         estimate=fake_estimate_inset)
    verdicts = io.read("clip_poses", settings, show="show", video_id="vid")
    assert set(verdicts["layout"]) == {"picture-in-picture"}
    poses = io.read("poses", settings, show="show", video_id="vid")
    assert dict(poses.group_by("role").agg(pl.col("panel").first()).iter_rows()) == {
        "host": "full", "guest": "inset"}


def test_a_split_screen_the_full_frame_already_sees_whole_keeps_those_detections() -> None:
    from tasks.pose.batch import panels_from_full_frame

    both = [frame(person(0.3), person(0.7))] * 19 + [frame(person(0.3))]
    tagged = panels_from_full_frame(both, 0.5, 0.95)
    assert tagged is not None and tagged[0].panels.tolist() == [LEFT, RIGHT]
    assert tagged[-1].panels.tolist() == [LEFT]
    # one panel only in most frames (what real split screens give): estimate the panels
    assert panels_from_full_frame([frame(person(0.3))] * 20, 0.5, 0.95) is None
    assert panels_from_full_frame([frame(person(0.3), person(0.4))] * 20, 0.5, 0.95) is None
