"""The fast path's ground truth: turns, words, joints and reproducibility (no rendering)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from storage_schemas.core.skeleton import SKELETON
from storage_schemas.core.vocab import ROLES
from tasks.gesture.keypoints import MEDIAPIPE_LANDMARKS, mediapipe_world_to_paper
from tasks.sources.synth_show import EpisodeTruth, generate_truth, grammar
from tasks.sources.synth_show.body import channel
from tasks.sources.synth_show.ground_truth import read_truth, write_truth


def _lm(truth: EpisodeTruth, name: str) -> np.ndarray:
    return truth.landmarks_world[:, :, MEDIAPIPE_LANDMARKS.index(name)]


def _kp(truth: EpisodeTruth, name: str) -> np.ndarray:
    return truth.keypoints_3d[:, :, SKELETON.index(name)]


def test_turns_alternate_and_fit_the_episode(short_truth: EpisodeTruth, short_config) -> None:
    assert short_truth.n_frames == 250 and short_truth.duration_s == 10.0
    turns = short_truth.turns
    assert len(turns) >= 2
    assert [t.speaker for t in turns] == [("host", "guest")[i % 2] for i in range(len(turns))]
    for a, b in zip(turns, turns[1:], strict=False):
        assert b.start_s > a.end_s  # no overlapping speech
    for t in turns:
        assert short_config.turn_min_s <= t.end_s - t.start_s <= short_config.turn_max_s
        assert t.start_s > 0.0 and t.end_s < short_truth.duration_s


def test_every_word_lies_inside_a_turn_of_its_speaker(short_truth: EpisodeTruth) -> None:
    assert len(short_truth.words) >= 10
    for word in short_truth.words:
        turn = short_truth.turns[word.turn_index]
        assert turn.speaker == word.speaker
        assert turn.start_s <= word.start_s < word.end_s <= turn.end_s
        assert word.text == word.text.lower() and word.text.isalnum()
        assert round(word.start_s, 3) == word.start_s  # VTT carries milliseconds


def test_speech_audio_is_where_the_words_are(short_truth: EpisodeTruth) -> None:
    sr = short_truth.sample_rate
    audio = short_truth.audio
    assert len(audio) == pytest.approx(10.0 * sr, abs=2)
    speech = np.zeros(len(audio), bool)
    for turn in short_truth.turns:
        # word times are rounded to the millisecond: allow that much at each edge
        speech[int((turn.start_s - 0.001) * sr):int((turn.end_s + 0.001) * sr) + 1] = True
    assert np.sqrt(np.mean(audio[speech] ** 2)) > 0.03
    assert np.abs(audio[~speech]).max() == 0.0  # silence between turns is silent
    assert len(short_truth.enrollment) > 5 * sr  # the host's sample says other text


def test_keypoints_follow_the_design_formulas_in_the_paper_frame(
        short_truth: EpisodeTruth) -> None:
    hips = 0.5 * (_lm(short_truth, "left_hip") + _lm(short_truth, "right_hip"))
    assert np.abs(hips).max() < 1e-6  # MediaPipe world: origin between the hips
    to_paper = mediapipe_world_to_paper
    s = to_paper(0.5 * (_lm(short_truth, "left_shoulder") + _lm(short_truth, "right_shoulder")))
    m = to_paper(0.5 * (_lm(short_truth, "mouth_left") + _lm(short_truth, "mouth_right")))
    e = to_paper(0.5 * (_lm(short_truth, "left_eye") + _lm(short_truth, "right_eye")))
    np.testing.assert_allclose(_kp(short_truth, "chest"), s + (m - s) / 4, atol=1e-5)
    np.testing.assert_allclose(_kp(short_truth, "neck"), s + 3 * (m - s) / 4, atol=1e-5)
    np.testing.assert_allclose(_kp(short_truth, "head_top"), e + 1.5 * (e - m), atol=1e-5)
    np.testing.assert_allclose(_kp(short_truth, "belly"), s / 2, atol=1e-5)
    # z up: head above neck above chest above belly above hips, in every frame
    heights = [_kp(short_truth, n)[..., 2] for n in ("head_top", "neck", "chest", "belly")]
    for upper, lower in zip(heights, heights[1:], strict=False):
        assert np.all(upper > lower)
    assert np.all(heights[-1] > _kp(short_truth, "left_hip")[..., 2])
    # a person facing the camera has the left shoulder at larger x (MediaPipe/paper x)
    assert np.all(_kp(short_truth, "left_shoulder")[..., 0] > _kp(short_truth,
                                                                    "right_shoulder")[..., 0])
    width = np.linalg.norm(_kp(short_truth, "left_shoulder") - _kp(short_truth,
                                                                     "right_shoulder"), axis=-1)
    assert width.min() > 0.28 and width.max() < 0.42  # metres, an adult's shoulders


def test_host_sits_left_and_both_stay_in_frame(short_truth: EpisodeTruth) -> None:
    x = short_truth.keypoints_2d[..., 0]  # (frames, 2, 12)
    host, guest = ROLES.index("host"), ROLES.index("guest")
    assert np.all(x[:, host].max(axis=-1) < 0.5) and np.all(x[:, guest].min(axis=-1) > 0.5)
    assert np.all((short_truth.keypoints_2d > 0) & (short_truth.keypoints_2d < 1))
    assert np.all(short_truth.visibility == 1.0)


def test_speakers_move_and_mouths_follow_the_audio(short_truth: EpisodeTruth) -> None:
    t = short_truth.frame_times()
    mouth = short_truth.channels[:, :, channel("mouth")]
    for r, role in enumerate(ROLES):
        mine = np.zeros(len(t), bool)
        for turn in short_truth.turns:
            if turn.speaker == role:
                # frame f's mouth is the audio level over [f, f + 1) / fps
                mine |= (t + 1 / short_truth.fps > turn.start_s) & (t < turn.end_s)
        assert mouth[mine, r].mean() > 0.2 and mouth[~mine, r].max() == 0.0
    wrists = short_truth.keypoints_3d[:, :, [SKELETON.index("left_wrist"),
                                            SKELETON.index("right_wrist")]]
    assert np.ptp(wrists, axis=0).max() > 0.15  # gestures, not a statue


def test_events_name_documented_rules_and_real_trigger_words(short_truth: EpisodeTruth) -> None:
    assert short_truth.events
    for event in short_truth.events:
        assert event.rule in grammar.RULES and event.role in ROLES
        if event.word_index >= 0:
            assert short_truth.words[event.word_index].text == event.trigger
        if event.rule in grammar.LISTENER_RULES:
            assert event.reacting_to == ("guest" if event.role == "host" else "host")


def test_same_seed_same_bytes_other_episode_other_truth(short_truth, short_config,
                                                        tmp_path) -> None:
    again = generate_truth(short_config, 0)
    a_json, a_npz = write_truth(short_truth, tmp_path / "a")
    b_json, b_npz = write_truth(again, tmp_path / "b")
    assert a_json.read_bytes() == b_json.read_bytes()
    assert a_npz.read_bytes() == b_npz.read_bytes()
    other = generate_truth(dataclasses.replace(short_config, seed=4), 0)
    assert other.words != short_truth.words
    assert not np.array_equal(other.keypoints_3d, short_truth.keypoints_3d)


def test_truth_files_read_back(short_truth, tmp_path) -> None:
    write_truth(short_truth, tmp_path)
    loaded = read_truth(tmp_path)
    assert loaded.video_id == short_truth.video_id
    np.testing.assert_array_equal(loaded.arrays["keypoints_3d"], short_truth.keypoints_3d)
    doc = json.loads((tmp_path / "truth.json").read_text())
    assert doc["roles"] == ["host", "guest"] and doc["track_ids"] == {"host": 0, "guest": 1}
    assert len(doc["words"]) == len(short_truth.words)
