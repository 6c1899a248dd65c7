"""The Synth Show filmed as real shows are: camera cuts to close-ups, a split-screen remote
interview, a walk-on third person; the truth lands on what was rendered."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from storage_schemas.core.errors import ConfigError
from tasks.sources.synth_show import SynthShowConfig, generate_truth
from tasks.sources.synth_show.cameras import GUEST_CLOSE, HOST_CLOSE, SPLIT, TWO_SHOT
from tasks.sources.synth_show.ground_truth import LoadedTruth, truth_document
from tasks.sources.synth_show.render import MASK_IDS, render_frames
from tasks.sources.synth_show.tables import clip_pose_rows, pose_table
from tests.tasks.sources.conftest import SHORT

pytestmark = pytest.mark.slow

LONG = dataclasses.replace(SHORT, min_duration_s=24.0, max_duration_s=24.0)


def _render(truth, picks):
    third = None if truth.third_channels is None else truth.third_channels[picks]
    return render_frames(truth.scene, truth.channels[picks], truth.view[picks],
                         truth.views.panels, third)


def _owner(masks: np.ndarray, keypoints_2d: np.ndarray) -> np.ndarray:
    """The mask id under every truth keypoint: (n, 12)."""
    h, w = masks.shape[1:]
    cols = np.clip((keypoints_2d[..., 0] * w).astype(int), 0, w - 1)
    rows = np.clip((keypoints_2d[..., 1] * h).astype(int), 0, h - 1)
    return masks[np.arange(len(masks))[:, None], rows, cols]


def test_options_are_checked_and_leave_the_plain_show_alone() -> None:
    with pytest.raises(ConfigError, match="split_screen"):
        dataclasses.replace(SHORT, split_screen=True, camera_cuts=True)
    # off = the episode key of before the options existed: plain episodes stay cached
    plain = SynthShowConfig(show="x")
    assert plain.episode_hash(0) != dataclasses.replace(plain, camera_cuts=True).episode_hash(0)


@pytest.fixture(scope="module")
def split_truth():
    return generate_truth(dataclasses.replace(SHORT, split_screen=True), 0)


@pytest.fixture(scope="module")
def cut_truth():
    return generate_truth(dataclasses.replace(LONG, camera_cuts=True), 0)


def _loaded(truth) -> LoadedTruth:
    return LoadedTruth(truth_document(truth),
                       {name: getattr(truth, name) for name in ("keypoints_2d", "keypoints_3d",
                                                                "visibility", "view")})


def test_a_split_screen_shows_each_person_in_their_own_half(split_truth) -> None:
    truth = split_truth
    assert (truth.view == SPLIT).all() and truth.views.cuts().tolist() == []
    picks = np.arange(0, truth.n_frames, 25)
    frames, masks = _render(truth, picks)
    half = frames.shape[2] // 2
    assert not (masks[:, :, half:] == MASK_IDS["host"]).any()
    assert not (masks[:, :, :half] == MASK_IDS["guest"]).any()
    for r, role in enumerate(("host", "guest")):
        assert (_owner(masks, truth.keypoints_2d[picks, r]) == MASK_IDS[role]).mean() > 0.97
    # a seam: the two rooms differ sharply across the middle column in most rows
    step = np.abs(frames[:, :, half].astype(int) - frames[:, :, half - 1].astype(int)).sum(-1)
    assert np.median(step) > 20


def test_camera_cuts_go_to_close_ups_of_the_speaker_and_back(cut_truth) -> None:
    truth = cut_truth
    views = truth.view
    assert views[0] == TWO_SHOT and {HOST_CLOSE, GUEST_CLOSE} & set(views.tolist())
    cuts = truth.views.cuts()
    assert len(cuts) >= 2 and (views[cuts] != views[cuts - 1]).all()
    close = np.flatnonzero(views != TWO_SHOT)
    picks = close[:: max(1, len(close) // 6)]
    _, masks = _render(truth, picks)
    for k, mask in zip(picks, masks, strict=True):
        role = "host" if views[k] == HOST_CLOSE else "guest"
        other = "guest" if role == "host" else "host"
        mine = (mask == MASK_IDS[role]).mean()
        assert mine > 0.15 and (mask == MASK_IDS[other]).mean() < 0.1 * mine
        r = ("host", "guest").index(role)
        assert (_owner(mask[None], truth.keypoints_2d[k, r][None]) == MASK_IDS[role]).mean() \
            > 0.9


def test_a_walk_on_guest_arrives_in_the_second_half_and_stays() -> None:
    truth = generate_truth(dataclasses.replace(LONG, third_person=True), 0)
    present = truth.third_present
    first = int(np.argmax(present))
    assert present[first:].all() and not present[:first].any()
    assert 0.4 * truth.n_frames <= first < truth.n_frames
    _, masks = _render(truth, np.array([first - 1, first, truth.n_frames - 1]))
    area = (masks == MASK_IDS["third"]).mean(axis=(1, 2))
    host = (masks == MASK_IDS["host"]).mean(axis=(1, 2))
    assert area[0] == 0 and (area[1:] > 0.3 * host[1:]).all()  # as big as the two, not a dot


def test_ground_truth_mode_writes_panels_shots_and_layouts(split_truth, cut_truth) -> None:
    split = pose_table(_loaded(split_truth), "s").to_pydict()
    assert {(r, p) for r, p in zip(split["role"], split["panel"], strict=True)} == {
        ("host", "left"), ("guest", "right")}
    assert {row["layout"] for row in clip_pose_rows(_loaded(split_truth))} == {"split screen"}
    rows = pose_table(_loaded(cut_truth), "s").to_pydict()
    view = cut_truth.view
    for clip in set(rows["clip_id"]):
        mine = [(f, shot) for c, f, shot, role in zip(rows["clip_id"], rows["frame"],
                                                       rows["shot"], rows["role"], strict=True)
                if c == clip and role == "host"]
        frames = np.array([f for f, _ in mine])
        shots = np.array([shot for _, shot in mine])
        # a new shot exactly where the view changes
        assert (np.diff(shots) == (np.diff(view[frames]) != 0)).all()
    layouts = {row["layout"] for row in clip_pose_rows(_loaded(cut_truth))}
    assert "two-shot" in "+".join(layouts) and "close-up" in "+".join(layouts)
