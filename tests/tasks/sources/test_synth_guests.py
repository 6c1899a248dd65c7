"""The Synth Show with two guests: a second guest's voice, turns, words and body, with truth,
and the real speaker stage telling the two guests apart on it."""

from __future__ import annotations

import dataclasses
from itertools import pairwise
from math import gcd

import numpy as np
import pytest

from storage_schemas.core.errors import ConfigError
from storage_schemas.core.vocab import GUEST, GUESTS, HOST, OTHER
from tasks.audio.captions import parse_vtt
from tasks.audio.speakers.stage import DROP_LATER_GUEST
from tasks.sources.synth_show import SynthShowConfig, generate_truth
from tasks.sources.synth_show.body import channel
from tasks.sources.synth_show.ground_truth import LoadedTruth, truth_document
from tasks.sources.synth_show.media import vtt_text
from tasks.sources.synth_show.render import MASK_IDS, render_frames
from tasks.sources.synth_show.tables import clip_pose_rows, clip_rows, pose_table, word_rows

pytestmark = pytest.mark.slow

GUEST2 = GUESTS[1]
TWO = SynthShowConfig(show="synth-two", n_episodes=2, seed=5, min_duration_s=60.0,
                      max_duration_s=60.0, guests=2)


@pytest.fixture(scope="module")
def truth():
    return generate_truth(TWO, 0)


def _loaded(truth) -> LoadedTruth:
    arrays = {name: getattr(truth, name) for name in ("keypoints_2d", "keypoints_3d",
                                                      "visibility", "view")}
    return LoadedTruth(truth_document(truth), arrays)


def test_guests_is_checked_and_one_guest_keeps_the_episode_key() -> None:
    with pytest.raises(ConfigError, match="guests must be 1 or 2"):
        SynthShowConfig(guests=3)
    with pytest.raises(ConfigError, match="third seat"):
        SynthShowConfig(guests=2, third_person=True)
    plain = SynthShowConfig()
    # the guest2 voice only matters with two guests: one guest's key ignores it
    assert dataclasses.replace(plain, guest2_voice="en+f4").episode_hash(0) == \
        plain.episode_hash(0)
    assert dataclasses.replace(plain, guests=2).episode_hash(0) != plain.episode_hash(0)


def test_a_second_guest_speaks_in_its_own_voice_from_the_third_seat(truth) -> None:
    speakers = [t.speaker for t in truth.turns]
    assert {HOST, GUEST, GUEST2} == set(speakers)
    assert truth.voices[GUEST2]["voice"] == TWO.guest2_voice
    words = [w for w in truth.words if w.speaker == GUEST2]
    assert words and {w.turn_index for w in words} == {
        t.index for t in truth.turns if t.speaker == GUEST2}
    # seated from the first frame, its mouth moving with its own turns only
    assert truth.third_present.all() and not np.isnan(truth.third_channels).any()
    mouth = truth.third_channels[:, channel("mouth")]
    times = truth.frame_times()
    talking = np.zeros(truth.n_frames, bool)
    for t in truth.turns:
        if t.speaker == GUEST2:
            talking |= (times >= t.start_s) & (times < t.end_s)
    assert mouth[talking].mean() > 0.2 > 10 * mouth[~talking].mean()
    # its speech is in the audio: loud inside its turns
    sr = truth.sample_rate
    inside = np.concatenate([truth.audio[int(t.start_s * sr):int(t.end_s * sr)]
                             for t in truth.turns if t.speaker == GUEST2])
    assert np.sqrt(np.mean(inside ** 2)) > 0.02
    # the gesture grammar's events still name their trigger word in `words`
    for e in truth.events:
        if e.word_index >= 0:
            assert truth.words[e.word_index].text == e.trigger
    # drawn: the third seat is a person as big as the two, in every frame
    picks = np.array([0, truth.n_frames // 2, truth.n_frames - 1])
    _, masks = render_frames(truth.scene, truth.channels[picks], truth.view[picks],
                             truth.views.panels, truth.third_channels[picks])
    third = (masks == MASK_IDS["third"]).mean(axis=(1, 2))
    host = (masks == MASK_IDS[HOST]).mean(axis=(1, 2))
    assert (third > 0.3 * host).all()


def test_guest_to_guest_changes_occur_across_a_show() -> None:
    changes = 0
    for index in range(TWO.n_episodes):
        turns = generate_truth(TWO, index).turns
        changes += sum(a.speaker != HOST and b.speaker != HOST and a.speaker != b.speaker
                       for a, b in pairwise(turns))
    assert changes >= 1


def test_ground_truth_tables_drop_the_second_guest_as_the_speaker_stage_does(truth) -> None:
    loaded = _loaded(truth)
    clips = clip_rows(loaded, "s")
    for clip, turn in zip(clips, truth.turns, strict=True):
        assert clip["speaker"] == turn.speaker
        assert clip["kept"] == (turn.speaker != GUEST2)
        assert clip["drop_reason"] == (DROP_LATER_GUEST if turn.speaker == GUEST2 else None)
    kept_ids = {c["clip_id"] for c in clips if c["kept"]}
    assert set(pose_table(loaded, "s").to_pydict()["clip_id"]) == kept_ids
    assert {r["clip_id"] for r in clip_pose_rows(loaded)} == kept_ids
    assert GUEST2 in {w["speaker"] for w in word_rows(loaded, "s")}
    # its captions carry its own voice tag, read back as its role
    parsed = parse_vtt(vtt_text(truth.words))
    assert [w.speaker for w in parsed] == [w.speaker for w in truth.words]


def test_real_speaker_stage_tells_the_two_guests_apart(truth) -> None:
    from scipy.signal import resample_poly

    from tasks.audio.speakers import (
        SegmentationConfig,
        SpeakerModels,
        embed_enrollment,
        segment_signal,
    )

    sr = 16_000
    g = gcd(sr, truth.sample_rate)

    def to_16k(x: np.ndarray) -> np.ndarray:
        return resample_poly(x, sr // g, truth.sample_rate // g).astype(np.float32)

    models, config = SpeakerModels.load(), SegmentationConfig(guests=2)
    enrollment = to_16k(truth.enrollment)
    result = segment_signal(to_16k(truth.audio), embed_enrollment(enrollment, models, config),
                            models, config, guests=2, enrollment_wav=enrollment)
    # the host's own sample passes the verification against the episode's own voices
    assert not result.verdicts, (result.verdicts, result.evidence)
    assert result.evidence is None or result.evidence.relative >= config.host_evidence
    times = np.arange(0, truth.duration_s, 0.05)
    pairs = []
    for x in times:
        who = [t.speaker for t in truth.turns if t.start_s <= x < t.end_s]
        got = [t.speaker for t in result.turns if t.start_s <= x < t.end_s]
        if len(who) == 1 and got and got[0] != OTHER:
            pairs.append((who[0], got[0]))
    # guests are named by speech time: score the better of the two namings
    best = max(np.mean([g == {GUEST: a, GUEST2: b}.get(w, w) for w, g in pairs])
               for a, b in ((GUEST, GUEST2), (GUEST2, GUEST)))
    assert best >= 0.95
