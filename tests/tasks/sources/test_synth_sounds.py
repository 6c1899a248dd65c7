"""The Synth Show's broadcast sound: the options, the truth of every sound, and the real speaker
stage on an episode with an audience, a band and cross-talk."""

from __future__ import annotations

from math import gcd

import numpy as np
import pytest

from storage_schemas.core.errors import ConfigError
from tasks.sources.synth_show import SynthShowConfig, generate_truth, sounds
from tasks.sources.synth_show.ground_truth import truth_document

SR = 16_000
BROADCAST = dict(n_episodes=1, min_duration_s=40, max_duration_s=45, reactions_per_min=5.0,
                 cross_talk=0.5, audience_snr_db=20.0, music_snr_db=25.0)


def test_sound_options_are_checked_and_off_keeps_the_episode_key() -> None:
    with pytest.raises(ConfigError, match="cross_talk"):
        SynthShowConfig(cross_talk=1.5)
    with pytest.raises(ConfigError, match="audience_snr_db"):
        SynthShowConfig(audience_snr_db=100.0)
    plain = SynthShowConfig()
    assert not plain.broadcast_sound
    assert SynthShowConfig(reactions_per_min=0.0, music_snr_db=None).episode_hash(0) == \
        plain.episode_hash(0)
    assert SynthShowConfig(music_snr_db=20.0).episode_hash(0) != plain.episode_hash(0)


def test_generators_are_seeded_and_not_silent() -> None:
    for kind in sounds.KINDS:
        a = sounds.make_event(kind, 2.0, SR, np.random.default_rng(1))
        b = sounds.make_event(kind, 2.0, SR, np.random.default_rng(1))
        assert a.shape == (2 * SR,) and np.array_equal(a, b)
        assert np.sqrt(np.mean(a.astype(np.float64) ** 2)) > 0.05


@pytest.fixture(scope="module")
def broadcast_truth():
    return generate_truth(SynthShowConfig(**BROADCAST), 0)


def test_broadcast_episode_has_the_truth_of_every_sound(broadcast_truth) -> None:
    truth = broadcast_truth
    kinds = [s.kind for s in truth.sounds]
    assert "murmur" in kinds and "music_bed" in kinds
    reactions = [s for s in truth.sounds if s.kind in sounds.KINDS]
    assert reactions, kinds
    # a reaction waits between two turns: no one speaks over it
    for s in reactions:
        assert not any(t.start_s < s.end_s and s.start_s < t.end_s for t in truth.turns)
    # cross-talk: some next turn starts before the previous one ends
    assert any(b.start_s < a.end_s for a, b in zip(truth.turns[:-1], truth.turns[1:], strict=True))
    assert truth_document(truth)["sounds"][0].keys() >= {"kind", "start_s", "end_s",
                                                         "level_db"}
    assert np.abs(truth.audio).max() <= 1.0


def test_real_speaker_stage_keeps_reactions_and_overlaps_out_of_kept_clips(
        broadcast_truth) -> None:
    from scipy.signal import resample_poly

    from tasks.audio.speakers import (
        SegmentationConfig,
        SpeakerModels,
        embed_enrollment,
        segment_audio,
    )

    truth = broadcast_truth
    g = gcd(SR, truth.sample_rate)

    def to_16k(x: np.ndarray) -> np.ndarray:
        return resample_poly(x, SR // g, truth.sample_rate // g).astype(np.float32)

    models, config = SpeakerModels.load(), SegmentationConfig()
    turns = segment_audio(to_16k(truth.audio), embed_enrollment(to_16k(truth.enrollment),
                                                                models, config), models, config)
    kept = [t for t in turns if t.reason is None and t.speaker != "other"]

    def kept_share(a: float, b: float) -> float:
        return sum(max(0.0, min(b, t.end_s) - max(a, t.start_s)) for t in kept) / (b - a)

    reactions = [s for s in truth.sounds if s.kind in sounds.KINDS]
    assert np.mean([kept_share(s.start_s, s.end_s) for s in reactions]) < 0.5
    overlaps = [(b.start_s, a.end_s) for a, b in zip(truth.turns[:-1], truth.turns[1:], strict=True)
                if b.start_s < a.end_s]
    assert np.mean([kept_share(a, b) for a, b in overlaps]) < 0.5
    # the speakers are still right where they speak alone
    times = np.arange(0, truth.duration_s, 0.05)
    right = total = 0
    for x in times:
        who = [t.speaker for t in truth.turns if t.start_s <= x < t.end_s]
        got = [t.speaker for t in turns if t.start_s <= x < t.end_s]
        if len(who) == 1 and got:
            total += 1
            right += got[0] == who[0]
    assert right / total >= 0.95
