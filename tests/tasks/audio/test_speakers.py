"""Speaker segmentation: pure steps on synthetic voices (fake VAD/embedder), the real models on
the real two-speaker sample, and clip rows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.vocab import HOST_NOT_FOUND, ONE_VOICE
from tasks.audio.speakers import (
    DROP_NON_SPEECH,
    DROP_OTHER,
    DROP_OVERLAP,
    MORE_VOICES,
    ReferenceTurn,
    SegmentationConfig,
    SpeakerModels,
    Turn,
    clip_rows,
    embed_enrollment,
    loud_non_speech,
    pure_windows,
    quietest_point,
    read_rttm,
    reference_changes,
    score_segmentation,
    segment_audio,
    segment_signal,
    speech_regions,
    viterbi_two_states,
    window_spans,
)
from tasks.audio.speakers.stage import DROP_HOST_NOT_FOUND, DROP_LATER_GUEST, segmentation_row
from tests.helpers import shared_fixture

SR = 16_000
TONES = {"host": 200.0, "guest": 600.0, "other": 1500.0}


class EnergyVAD:
    """Speech = loud 32 ms frames (the synthetic voices are tones over silence)."""

    frame_s = 512 / SR

    def speech_probability(self, wav: np.ndarray) -> np.ndarray:
        n = len(wav) // 512
        rms = np.sqrt(np.mean(wav[: n * 512].reshape(n, 512) ** 2, axis=1))
        return np.clip(rms / 0.05, 0, 1).astype(np.float32)


class BandEmbedder:
    """A 'voice embedding' = normalised power in three frequency bands around the tones."""

    def embed_windows(self, wav: np.ndarray, spans: np.ndarray) -> np.ndarray:
        out = []
        for start, end in spans:
            spec = np.abs(np.fft.rfft(wav[start:end])) ** 2
            freqs = np.fft.rfftfreq(end - start, 1 / SR)
            bands = [spec[(freqs > lo) & (freqs < hi)].sum()
                     for lo, hi in ((100, 400), (400, 1000), (1000, 2500))]
            v = np.asarray(bands) + 1e-3 * sum(bands)
            out.append(v / np.linalg.norm(v))
        return np.asarray(out, dtype=np.float32)


FAKE = SpeakerModels(vad=EnergyVAD(), embedder=BandEmbedder())


def voices(script: list[tuple[str, float]], seed: int = 0) -> np.ndarray:
    """Concatenated tone 'turns' (speaker, seconds), 'pause' = near-silence."""
    rng = np.random.default_rng(seed)
    parts = []
    for who, seconds in script:
        t = np.arange(int(seconds * SR)) / SR
        if who == "pause":
            parts.append(0.001 * rng.standard_normal(len(t)))
        else:
            parts.append(0.3 * np.sin(2 * np.pi * TONES[who] * t)
                         + 0.002 * rng.standard_normal(len(t)))
    return np.concatenate(parts).astype(np.float32)


def test_config_validation_names_the_field() -> None:
    with pytest.raises(ConfigError, match="hop_s"):
        SegmentationConfig(hop_s=0)
    with pytest.raises(ConfigError, match="min_clip_s"):
        SegmentationConfig(min_clip_s=5, max_clip_s=2)
    with pytest.raises(ConfigError, match="windows_s"):
        SegmentationConfig(windows_s=(10.0,))
    with pytest.raises(ConfigError, match=r"show.toml \[segmentation\].*unknown.*bogus"):
        SegmentationConfig.from_mapping({"bogus": 1}, "show.toml [segmentation]")
    assert SegmentationConfig.from_mapping({"windows_s": [1.2]}, "x").windows_s == (1.2,)


def test_speech_regions_hysteresis_and_min_lengths() -> None:
    prob = np.array([0, 0.9, 0.9, 0.4, 0.9, 0, 0, 0, 0.9, 0, 0, 0.8, 0.8, 0.8, 0.1])
    regions = speech_regions(prob, 0.1, threshold=0.5, min_speech_s=0.15, min_silence_s=0.15)
    # 0.4 stays above the low threshold (0.35); the lone 0.9 at frame 8 is too short.
    assert regions.ravel().tolist() == pytest.approx([0.1, 0.5, 1.1, 1.4])


def test_window_spans_cover_each_region() -> None:
    spans = window_spans(np.array([[0.0, 0.5], [1.0, 3.0]]), window_s=1.0, hop_s=0.4)
    assert spans[0].tolist() == [0.0, 0.5]  # a short region is one window
    assert spans[1].tolist() == [1.0, 2.0]
    assert 3.0 - 0.2 <= spans[-1][1] <= 3.0  # the tail is covered to within half a hop
    assert all(b - a == pytest.approx(1.0) for a, b in spans[1:])


def test_viterbi_penalty_removes_blips() -> None:
    score = np.array([1, 1, 1, -0.2, 1, 1, -1, -1, -1, -1])
    assert viterbi_two_states(score, 0.0).tolist() == [0, 0, 0, 1, 0, 0, 1, 1, 1, 1]
    assert viterbi_two_states(score, 0.5).tolist() == [0, 0, 0, 0, 0, 0, 1, 1, 1, 1]


def test_segmentation_restores_the_callers_torch_threads() -> None:
    import torch

    wav = voices([("host", 3.0), ("pause", 0.3), ("guest", 2.5)])
    enrollment = embed_enrollment(voices([("host", 2.0)], seed=1), FAKE, SegmentationConfig())
    before = torch.get_num_threads()
    wanted = 2 if before == 1 else 1
    try:
        torch.set_num_threads(wanted)
        segment_audio(wav, enrollment, FAKE, SegmentationConfig(torch_threads=3))
        assert torch.get_num_threads() == wanted
    finally:
        torch.set_num_threads(before)


def test_segmentation_bounds_the_blas_threads_inside_and_restores_them() -> None:
    from threadpoolctl import threadpool_info, threadpool_limits

    seen: list[int] = []

    class Recording(BandEmbedder):
        def embed_windows(self, wav: np.ndarray, spans: np.ndarray) -> np.ndarray:
            seen.extend(p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas")
            return super().embed_windows(wav, spans)

    models = SpeakerModels(vad=EnergyVAD(), embedder=Recording())
    wav = voices([("host", 3.0), ("pause", 0.3), ("guest", 2.5)])
    with threadpool_limits(limits=2, user_api="blas"):
        enrollment = embed_enrollment(voices([("host", 2.0)], seed=1), models,
                                      SegmentationConfig())
        segment_audio(wav, enrollment, models, SegmentationConfig(torch_threads=1))
        after = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
    assert seen and set(seen) == {1}
    assert set(after) == {2}


def test_an_enrollment_is_embedded_once_per_sample_and_setting() -> None:
    calls: list[int] = []

    class Counting(BandEmbedder):
        def embed_windows(self, wav: np.ndarray, spans: np.ndarray) -> np.ndarray:
            calls.append(len(spans))
            return super().embed_windows(wav, spans)

    models = SpeakerModels(vad=EnergyVAD(), embedder=Counting())
    sample = voices([("host", 2.0)], seed=1)
    first = embed_enrollment(sample, models, SegmentationConfig())
    again = embed_enrollment(sample.copy(), models, SegmentationConfig())
    assert len(calls) == 1 and np.array_equal(first, again)
    embed_enrollment(sample, models, SegmentationConfig(hop_s=0.1))  # another setting
    embed_enrollment(voices([("guest", 2.0)], seed=2), models, SegmentationConfig())
    assert len(calls) == 3
    again[:] = 0  # the caller's copy: the remembered voice is unchanged
    assert np.array_equal(embed_enrollment(sample, models, SegmentationConfig()), first)


def test_silero_onnx_probabilities_are_the_wrappers() -> None:
    """The VAD's own chunk loop gives silero's OnnxWrapper.audio_forward probabilities."""
    import torch

    from tasks.audio.speakers import SileroVAD
    from tasks.audio.speech import speaker

    vad = SileroVAD(onnx=True)
    said = speaker().say("so tell me, how many dogs did you have?", "en-us+m3", 165, 45)
    wav = np.concatenate([np.zeros(SR // 2, np.float32), said.samples.astype(np.float32),
                          np.zeros(1000, np.float32)])  # not a whole number of chunks
    vad._model.reset_states()
    with torch.inference_mode():
        expected = vad._model.audio_forward(torch.from_numpy(wav)[None], SR)[0].numpy()
    probs = vad.speech_probability(wav)
    assert probs.shape == expected.shape == (-(-len(wav) // 512),)
    np.testing.assert_allclose(probs, expected, atol=1e-6)
    assert probs.max() > 0.9 and probs[:10].max() < 0.5  # speech found, leading silence not


def test_quietest_point_is_the_middle_of_the_pause() -> None:
    prob = np.ones(100)
    prob[40:50] = 0.0
    assert quietest_point(prob, 0.01, 0.2, 0.8) == pytest.approx(0.45)


def test_two_voices_cut_in_the_pauses_and_host_found_by_enrollment() -> None:
    wav = voices([("host", 3.0), ("pause", 0.3), ("guest", 2.5), ("pause", 0.25),
                  ("host", 3.0), ("pause", 0.3), ("guest", 2.0)])
    enrollment = embed_enrollment(voices([("host", 2.0)], seed=1), FAKE, SegmentationConfig())
    turns = segment_audio(wav, enrollment, FAKE, SegmentationConfig())
    assert [t.speaker for t in turns] == ["host", "guest", "host", "guest"]
    cuts = [t.start_s for t in turns[1:]]
    assert cuts == pytest.approx([3.15, 5.925, 9.2], abs=0.1)  # inside the pauses
    assert all(t.confidence > 0.8 for t in turns)

    # the same audio with the guest's voice enrolled swaps the names
    guest = embed_enrollment(voices([("guest", 2.0)], seed=2), FAKE, SegmentationConfig())
    swapped = segment_audio(wav, guest, FAKE, SegmentationConfig())
    assert [t.speaker for t in swapped] == ["guest", "host", "guest", "host"]


def test_a_change_without_a_pause_is_dropped_as_overlap_either_side() -> None:
    # The guest starts before the host stops (0.4 s of both at once), no pause anywhere.
    host = voices([("host", 6.0)])
    guest = voices([("guest", 6.0)], seed=3)
    wav = np.zeros(int(11.6 * SR), np.float32)
    wav[: len(host)] += host
    wav[int(5.6 * SR): int(5.6 * SR) + len(guest)] += guest
    config = SegmentationConfig()
    enrollment = embed_enrollment(voices([("host", 2.0)], seed=1), FAKE, config)
    turns = segment_audio(wav, enrollment, FAKE, config)
    assert [(t.speaker, t.reason) for t in turns] == [
        ("host", None), ("host", "overlap"), ("guest", "overlap"), ("guest", None)]
    cut = turns[2].start_s
    assert 5.3 < cut < 6.3
    assert turns[1].duration_s == pytest.approx(0.5) and turns[2].duration_s == pytest.approx(0.5)
    rows = clip_rows("s", "v", turns, config)
    assert [r["kept"] for r in rows] == [True, False, False, True]
    assert rows[1]["drop_reason"] == DROP_OVERLAP
    # no kept clip reaches into the overlap (5.6-6.0 s)
    assert rows[0]["end_s"] <= 5.6 + 0.1 and rows[3]["start_s"] >= 6.0 - 0.1
    # off by setting
    plain = segment_audio(wav, enrollment, FAKE, SegmentationConfig(overlap_guard_s=0))
    assert [(t.speaker, t.reason) for t in plain] == [("host", None), ("guest", None)]


def test_loud_non_speech_is_cut_out_of_the_turns_and_silence_is_not() -> None:
    # host, 2 s of applause-like noise the VAD does not call speech, guest; then a 2 s silence
    # inside the guest's turn, which stays in the turn.
    rng = np.random.default_rng(5)
    wav = voices([("host", 5.0), ("pause", 2.0), ("guest", 3.0), ("pause", 2.0),
                  ("guest", 3.0)])
    noise = 0.015 * rng.standard_normal(2 * SR)  # -36 dBFS: loud, but no speech to the VAD
    wav[5 * SR: 7 * SR] += noise.astype(np.float32)
    config = SegmentationConfig()
    prob = FAKE.vad.speech_probability(wav)
    sounds = loud_non_speech(wav, prob, FAKE.vad.frame_s, config.vad_threshold, SR)
    assert len(sounds) == 1 and sounds[0] == pytest.approx([5.0, 7.0], abs=0.1)
    enrollment = embed_enrollment(voices([("host", 2.0)], seed=1), FAKE, config)
    turns = segment_audio(wav, enrollment, FAKE, config)
    assert [(t.speaker, t.reason) for t in turns] == [
        ("host", None), ("other", "non-speech"), ("guest", None)]
    assert turns[1].start_s == pytest.approx(5.0, abs=0.1)
    assert turns[1].end_s == pytest.approx(7.0, abs=0.1)
    assert turns[2].end_s > 14.5  # the guest's silent pause is still the guest's
    rows = clip_rows("s", "v", turns, config)
    assert rows[1]["drop_reason"] == DROP_NON_SPEECH and not rows[1]["kept"]
    plain = segment_audio(wav, enrollment, FAKE, SegmentationConfig(min_sound_s=0))
    assert [t.speaker for t in plain] == ["host", "guest"]


def test_a_long_window_over_a_change_loses_its_vote() -> None:
    """Long windows whose finer windows disagree on the voice straddle a change: impure."""
    fine_spans = np.array([[0.0, 1.0], [0.5, 1.5], [1.0, 2.0], [2.0, 3.0]])
    fine_labels = np.array([1, 0, 0, 0])  # guest, then host
    long = np.array([[0.0, 1.6], [1.0, 2.6], [1.4, 3.0], [2.5, 3.5]])
    # [0, 1.6] holds a guest window and a host one; [2.5, 3.5] holds no finer window at all
    assert pure_windows(long, fine_spans, fine_labels).tolist() == [False, True, True, True]


@pytest.mark.parametrize(("who", "expected"), [("host", "host"), ("guest", "guest")])
def test_one_voice_is_not_split_in_two(who: str, expected: str) -> None:
    """A monologue (or a video without the host) stays one speaker, not two clusters."""
    wav = voices([(who, 4.0), ("pause", 0.4), (who, 3.0), ("pause", 0.3), (who, 4.0)])
    enrollment = embed_enrollment(voices([("host", 2.0)], seed=1), FAKE, SegmentationConfig())
    turns = segment_audio(wav, enrollment, FAKE, SegmentationConfig())
    assert {t.speaker for t in turns} == {expected}


def test_long_videos_cluster_a_subsample_and_score_every_window() -> None:
    wav = voices([("host", 3.0), ("pause", 0.3), ("guest", 2.5), ("pause", 0.25),
                  ("host", 3.0), ("pause", 0.3), ("guest", 2.0)])
    config = SegmentationConfig(max_cluster_windows=12)  # ~50 windows per scale here
    enrollment = embed_enrollment(voices([("host", 2.0)], seed=1), FAKE, config)
    turns = segment_audio(wav, enrollment, FAKE, config)
    full = segment_audio(wav, enrollment, FAKE, SegmentationConfig())
    assert [(t.speaker, round(t.start_s, 2)) for t in turns] == \
        [(t.speaker, round(t.start_s, 2)) for t in full]


def test_third_voice_becomes_other_and_is_dropped() -> None:
    wav = voices([("host", 5.0), ("pause", 0.3), ("guest", 6.0), ("pause", 0.3),
                  ("other", 5.0), ("pause", 0.3), ("host", 3.0)])
    config = SegmentationConfig()
    enrollment = embed_enrollment(voices([("host", 2.0)], seed=1), FAKE, config)
    result = segment_signal(wav, enrollment, FAKE, config)
    turns = list(result.turns)
    assert [t.speaker for t in turns] == ["host", "guest", "other", "host"]
    assert result.verdicts == (MORE_VOICES,)
    # the manifest says two guests: the third voice is the second guest
    two = segment_signal(wav, enrollment, FAKE, config, guests=2)
    assert [t.speaker for t in two.turns] == ["host", "guest", "guest2", "host"]
    assert two.verdicts == ()
    rows = clip_rows("show", "vid", turns, config)
    other = rows[2]
    assert other["kept"] is False and other["drop_reason"] == DROP_OTHER
    assert other["confidence"] == 0.0
    assert [r["clip_id"] for r in rows] == ["vid-c0000", "vid-c0001", "vid-c0002", "vid-c0003"]


def test_min_and_max_clip_lengths() -> None:
    wav = voices([("host", 9.0), ("pause", 0.4), ("host", 9.0), ("pause", 0.3),
                  ("guest", 0.6), ("pause", 0.3), ("host", 2.0), ("pause", 0.3),
                  ("guest", 4.0)])
    config = SegmentationConfig(max_clip_s=12.0, min_clip_s=1.0)
    enrollment = embed_enrollment(voices([("host", 2.0)], seed=1), FAKE, config)
    turns = segment_audio(wav, enrollment, FAKE, config)
    assert all(t.duration_s <= 12.0 for t in turns)
    # the 18 s host turn is split at its pause (9.0-9.4 s), not in the middle of speech
    assert turns[0].speaker == turns[1].speaker == "host"
    assert turns[0].end_s == pytest.approx(9.2, abs=0.1)
    rows = clip_rows("s", "v", turns, config)
    short = [r for r in rows if r["speaker"] == "guest" and r["end_s"] - r["start_s"] < 1]
    assert len(short) == 1 and short[0]["kept"] is False
    assert "shorter than min_clip_s" in short[0]["drop_reason"]


def test_enrollment_without_speech_is_an_input_error() -> None:
    with pytest.raises(InputError, match="no speech"):
        embed_enrollment(voices([("pause", 2.0)]), FAKE, SegmentationConfig())


def test_scoring_matches_boundaries_one_to_one() -> None:
    reference = [ReferenceTurn(0, 2, "a"), ReferenceTurn(2.2, 4, "b"), ReferenceTurn(3, 3.5, "a"),
                 ReferenceTurn(4.1, 6, "a")]
    # the turn inside b's turn is an interjection: changes are at 2.1 and 4.05 only
    assert reference_changes(reference) == pytest.approx([2.1, 4.05])
    turns = [Turn(0, 2.0, "host", 1), Turn(2.0, 2.5, "guest", 1), Turn(2.5, 4.0, "guest", 1),
             Turn(4.0, 6, "guest", 1)]
    score = score_segmentation(turns, reference, {"a": "host", "b": "guest"})
    assert score.boundary_precision == 1.0 and score.boundary_recall == 0.5
    assert score.label_accuracy == pytest.approx((2.0 + 1.3 + 0) / (2.0 + 1.3 + 1.9), abs=0.01)


@pytest.mark.slow
def test_real_models_on_the_real_sample() -> None:
    """silero-vad + resemblyzer on the real conversation: near the benchmark's numbers."""
    from tasks.audio.decode import decode_audio_file

    audio = decode_audio_file(shared_fixture("audio/sample.wav"))
    reference = read_rttm(shared_fixture("audio/sample.rttm"))
    config = SegmentationConfig()
    models = SpeakerModels.load()
    enrollment = embed_enrollment(audio.slice(10.57, 14.49), models, config)
    turns = segment_audio(audio.samples, enrollment, models, config)
    score = score_segmentation(turns, reference, {"speaker90": "host", "speaker91": "guest"})
    assert score.label_accuracy >= 0.95
    assert score.boundary_f1 >= 0.8
    # Sheila's "Hello?" (7.63-8.16 s) runs into Diane's reply with no silence between: the 1.6 s
    # windows starting there straddle the change, and the 1.0 s ones decide it (guest)
    assert {t.speaker for t in turns if t.start_s <= 7.9 < t.end_s} == {"guest"}
    # the host's longest turn is labelled host, the guest's longest guest
    at = {t.speaker: t for t in turns if t.start_s <= 12.0 < t.end_s or t.start_s <= 25 < t.end_s}
    assert at["host"].start_s <= 12.0 < at["host"].end_s
    assert at["guest"].start_s <= 25.0 < at["guest"].end_s
    # one speaker alone is one voice: Sheila's long turn is all guest, Diane's all host
    sheila = segment_audio(audio.slice(21.8, 28.4), enrollment, models, config)
    diane = segment_audio(audio.slice(10.6, 14.4), enrollment, models, config)
    assert {t.speaker for t in sheila} == {"guest"}
    assert {t.speaker for t in diane} == {"host"}


@pytest.mark.slow
def test_real_models_on_a_synth_show_episode() -> None:
    """The generator's two espeak voices: accuracy >= 0.97 against its turn truth."""
    from math import gcd

    from scipy.signal import resample_poly

    synth = pytest.importorskip("tasks.sources.synth_show")
    truth = synth.generate_truth(synth.SynthShowConfig(n_episodes=1, min_duration_s=25,
                                                       max_duration_s=35), 0)
    g = gcd(SR, truth.sample_rate)

    def to_16k(x: np.ndarray) -> np.ndarray:
        return resample_poly(x, SR // g, truth.sample_rate // g).astype(np.float32)

    models, config = SpeakerModels.load(), SegmentationConfig()
    turns = segment_audio(to_16k(truth.audio), embed_enrollment(to_16k(truth.enrollment),
                                                                models, config), models, config)
    reference = [ReferenceTurn(t.start_s, t.end_s, t.speaker) for t in truth.turns]
    score = score_segmentation(turns, reference, {"host": "host", "guest": "guest"})
    assert score.label_accuracy >= 0.97
    assert score.boundary_f1 >= 0.9


def test_an_absent_host_is_a_verdict_and_drops_the_video() -> None:
    """Enrolled with a voice that never speaks: the two voices are still told apart, no voice
    is named host, and every clip is dropped with the reason."""
    wav = voices([("host", 3.0), ("pause", 0.3), ("guest", 3.0), ("pause", 0.3),
                  ("host", 3.0), ("pause", 0.3), ("guest", 3.0)])
    config = SegmentationConfig()
    stranger = embed_enrollment(voices([("other", 2.0)], seed=1), FAKE, config)
    result = segment_signal(wav, stranger, FAKE, config)
    assert HOST_NOT_FOUND in result.verdicts
    assert [t.speaker for t in result.turns] == ["guest", "guest2", "guest", "guest2"] or \
        [t.speaker for t in result.turns] == ["guest2", "guest", "guest2", "guest"]
    rows = clip_rows("s", "v", result.turns, config, result.verdicts)
    assert not any(r["kept"] for r in rows)
    assert {r["drop_reason"] for r in rows} == {DROP_HOST_NOT_FOUND}
    row = segmentation_row("s", "v", result, config)
    assert row["n_voices"] == 2 and row["verdicts"] == HOST_NOT_FOUND
    assert row["host_margin"] < config.host_margin


def test_one_voice_is_a_verdict() -> None:
    wav = voices([("guest", 4.0), ("pause", 0.4), ("guest", 3.0), ("pause", 0.3),
                  ("guest", 4.0)])
    config = SegmentationConfig()
    enrollment = embed_enrollment(voices([("host", 2.0)], seed=1), FAKE, config)
    result = segment_signal(wav, enrollment, FAKE, config)
    assert result.verdicts == (ONE_VOICE,)
    row = segmentation_row("s", "v", result, config)
    assert row["n_voices"] == 1 and row["host_margin"] is None


def test_second_guest_clips_are_cut_and_dropped_with_a_reason() -> None:
    turns = [Turn(0, 3, "host", 0.9), Turn(3, 6, "guest", 0.9), Turn(6, 9, "guest2", 0.9)]
    rows = clip_rows("s", "v", turns, SegmentationConfig(guests=2))
    assert [r["kept"] for r in rows] == [True, True, False]
    assert rows[2]["drop_reason"] == DROP_LATER_GUEST and rows[2]["speaker"] == "guest2"


def test_speech_unlike_its_voice_for_a_second_becomes_other() -> None:
    """Relative to each voice: a 2 s run far below the voice's usual similarity is `other`
    (laughter, music, a close third voice); a 0.3 s dip (a breath) stays with the voice."""
    from tasks.audio.speakers.segment import unlike_its_voice

    config = SegmentationConfig()
    times = np.arange(400) * config.frame_s
    rng = np.random.default_rng(0)
    path = np.repeat([0, 1], 200)
    chosen = np.where(path == 0, 0.9, 0.6) + 0.01 * rng.standard_normal(400)
    chosen[50:90] -= 0.2   # 2 s, voice 0
    chosen[120:126] -= 0.2  # 0.3 s, voice 0
    chosen[300:330] -= 0.02  # voice 1, within its own spread
    unknown = unlike_its_voice(times, chosen, path, config)
    assert unknown[50:90].all() and unknown.sum() == 40
    assert not unlike_its_voice(times, chosen, path, SegmentationConfig(unknown_z=0)).any()


def test_an_unknown_embedder_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="embedder='ecapa' must be one of"):
        SegmentationConfig(embedder="ecapa")


def _campplus():
    import importlib.util

    from tasks.audio.speakers import CamPlusPlusEmbedder

    if importlib.util.find_spec("senko") is None:  # (importing senko needs its diarizer's deps)
        pytest.skip("senko (CAM++ network and weights) is installed by `make setup`")

    return CamPlusPlusEmbedder()


def _librispeech(name: str) -> np.ndarray:
    from tasks.audio.decode import decode_audio_file

    return decode_audio_file(shared_fixture(f"audio/librispeech/long/{name}.flac")).samples


def test_campplus_windows_of_one_signal_equal_each_window_alone() -> None:
    """The log-mel frames are computed once per signal: a window cut from them gives the
    embedding of the same samples embedded on their own."""
    embedder = _campplus()
    wav = _librispeech("1998-15444-0000")[:8 * SR]
    spans = np.array([[0, SR], [3200, 3200 + 16 * SR // 10], [4 * SR, 6 * SR]])
    together = embedder.embed_windows(wav, spans)
    alone = np.concatenate([embedder.embed_windows(wav[a:b], np.array([[0, b - a]]))
                            for a, b in spans])
    assert together.shape == (3, 192)
    np.testing.assert_allclose(np.linalg.norm(together, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(together, alone, atol=1e-4)
    assert not np.allclose(together[0], together[2], atol=0.05)  # different audio, new vector
    # a span too short for one 25 ms frame is a zero row, not an error
    assert not embedder.embed_windows(wav, np.array([[0, 100]])).any()


def test_campplus_tells_real_voices_apart() -> None:
    """Two women and a man of LibriSpeech: every 1.6 s window is closer to the mean of its own
    speaker's other utterance than to the other speakers' (same-sex pair included)."""
    embedder = _campplus()
    n = 16 * SR // 10
    means, tests = {}, {}
    for name, utterances in {"533": ("533-1066-0001", "533-1066-0002"),
                             "1998": ("1998-15444-0000", "1998-15444-0002"),
                             "1688": ("1688-142285-0000", "1688-142285-0001")}.items():
        for k, utterance in enumerate(utterances):
            wav = _librispeech(utterance)
            spans = np.array([[s, s + n] for s in range(0, len(wav) - n, n)])
            emb = embedder.embed_windows(wav, spans)
            if k == 0:
                means[name] = emb.mean(axis=0) / np.linalg.norm(emb.mean(axis=0))
            else:
                tests[name] = emb
    names = list(means)
    centre = np.stack([means[m] for m in names])
    for name, emb in tests.items():
        nearest = np.argmax(emb @ centre.T, axis=1)
        assert np.mean(nearest == names.index(name)) >= 0.9, name


def test_the_one_voice_host_gate_follows_the_embedder_unless_set() -> None:
    from dataclasses import replace

    assert SegmentationConfig().one_voice_host_match == 0.86
    campplus = SegmentationConfig(embedder="campplus")
    assert campplus.one_voice_host_match == 0.72  # CAM++ scores everyone lower
    assert replace(campplus, host_match=0.8).one_voice_host_match == 0.8
    assert replace(SegmentationConfig(host_match=None), embedder="campplus").host_match is None


def test_a_sound_onset_given_to_the_next_speaker_joins_the_sound() -> None:
    """The VAD calls the start of laughter speech and the voice after it takes those frames:
    that short stretch is the sound's, so the change of speaker is across the sound."""
    from tasks.audio.speakers.turns import NON_SPEECH as NS
    from tasks.audio.speakers.turns import _sound_onsets_to_sounds

    def run(*items):
        turns = []
        for speaker, a, b in items:
            reason = NS if speaker == "sound" else None
            turns.append(Turn(a, b, "other" if reason else speaker, 0.0 if reason else 0.9,
                              reason))
        return [(t.speaker if t.reason is None else "sound", t.start_s, t.end_s)
                for t in _sound_onsets_to_sounds(turns, 1.5)]

    # onset before the sound, given to the speaker after it
    assert run(("guest", 0, 10), ("host", 10, 10.5), ("sound", 10.5, 12), ("host", 12, 15)) \
        == [("guest", 0, 10), ("sound", 10, 12), ("host", 12, 15)]
    # its tail after the sound, given to the speaker before it
    assert run(("guest", 0, 10), ("sound", 10, 12), ("guest", 12, 12.4), ("host", 12.4, 15)) \
        == [("guest", 0, 10), ("sound", 10, 12.4), ("host", 12.4, 15)]
    # a backchannel of another voice just before laughter stays: the guest goes on after it
    kept = [("guest", 0, 10), ("host", 10, 10.5), ("sound", 10.5, 12), ("guest", 12, 15)]
    assert run(*kept) == kept
    # a stretch long enough to be judged by its voice stays
    long = [("guest", 0, 10), ("host", 10, 11.6), ("sound", 11.6, 12), ("host", 12, 15)]
    assert run(*long) == long


def _chord(parts: dict[float, float], seconds: float, seed: int = 0) -> np.ndarray:
    """A 'voice' of several tones (frequency: amplitude): its band embedding lies between the
    single tones' (BandEmbedder), so voices can be made near each other."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * SR)) / SR
    wav = sum(a * np.sin(2 * np.pi * f * t) for f, a in parts.items())
    return (wav + 0.002 * rng.standard_normal(len(t))).astype(np.float32)


HOST_CHORD = {200.0: 0.3}
GUEST_CHORD = {200.0: 0.21, 600.0: 0.21}  # 0.71 cosine to the host
# Nearer the host (0.62) than the guest (0.44), by more than host_margin, yet further from the
# host than the guest is: a stranger of the host's "sex".
STRANGER_CHORD = {200.0: 0.24, 1500.0: 0.27}


def _panel() -> np.ndarray:
    pause = voices([("pause", 0.3)])
    turns = [_chord(HOST_CHORD if k % 2 == 0 else GUEST_CHORD, 3.0, seed=k) for k in range(8)]
    return np.concatenate([x for turn in turns for x in (turn, pause)])


def test_a_stranger_nearer_one_voice_by_the_margin_is_still_not_the_host() -> None:
    """The margin alone takes the stranger's nearest voice for the host; against the video's
    own evidence (the voice's own pieces vs the other voice's) the stranger lies below the
    other person, and the host is not found. The host's own enrollment passes."""
    wav, config = _panel(), SegmentationConfig()
    stranger_wav = _chord(STRANGER_CHORD, 2.0, seed=9)
    stranger = embed_enrollment(stranger_wav, FAKE, config)
    by_margin = segment_signal(wav, stranger, FAKE, config)  # no audio: the margin decides
    assert HOST_NOT_FOUND not in by_margin.verdicts and by_margin.evidence is None
    checked = segment_signal(wav, stranger, FAKE, config, enrollment_wav=stranger_wav)
    assert checked.verdicts == (HOST_NOT_FOUND,)
    assert checked.evidence is not None and checked.evidence.relative < config.host_evidence
    assert checked.evidence.another > checked.evidence.similarity
    assert sorted({t.speaker for t in checked.turns}) == ["guest", "guest2"]
    rows = clip_rows("s", "v", checked.turns, config, checked.verdicts)
    assert not any(r["kept"] for r in rows)
    host_wav = _chord(HOST_CHORD, 2.0, seed=11)
    own = segment_signal(wav, embed_enrollment(host_wav, FAKE, config), FAKE, config,
                         enrollment_wav=host_wav)
    assert own.verdicts == () and own.evidence.relative > 0.8
    assert {t.speaker for t in own.turns} == {"host", "guest"}
    off = segment_signal(wav, stranger, FAKE, SegmentationConfig(host_evidence=None),
                         enrollment_wav=stranger_wav)
    assert off.verdicts == () and off.evidence is None
    with pytest.raises(ConfigError, match="host_evidence"):
        SegmentationConfig(host_evidence=1.5)


def test_the_enrollment_is_heard_in_the_videos_own_noise() -> None:
    """The enrollment is brought to the video's speech level with the video's background laid
    under it: in a humming video it takes on the hum; in a quiet one it stays itself."""
    from tasks.audio.speakers.enrollment import in_the_videos_noise

    config = SegmentationConfig()
    rng = np.random.default_rng(3)
    clean_video = _panel()
    hum = (0.02 * np.sin(2 * np.pi * 1500.0 * np.arange(len(clean_video)) / SR)).astype(
        np.float32)  # a steady room sound in the other band, under everything
    noisy_video = clean_video + hum + 0.001 * rng.standard_normal(len(hum)).astype(np.float32)
    enrollment = _chord(HOST_CHORD, 2.0, seed=4)
    plain = embed_enrollment(enrollment, FAKE, config)
    for video, moved in ((clean_video, False), (noisy_video, True)):
        prob = FAKE.vad.speech_probability(video)
        regions = speech_regions(prob, FAKE.vad.frame_s, config.vad_threshold)
        vector, speech_s = in_the_videos_noise(enrollment, video, prob, FAKE.vad.frame_s,
                                               regions, FAKE, config)
        assert speech_s == pytest.approx(2.0, abs=0.1)
        # the hum's band (the third) grows only where the video hums
        assert (float(vector[2]) > 3 * float(plain[2])) == moved, (vector, plain)


@pytest.mark.slow
def test_real_voices_a_strangers_enrollment_finds_no_host_and_the_hosts_does() -> None:
    """Real LibriSpeech dialogue (the broadcast benchmark's dialogue 4: two women), enrolled
    with a third woman: by the margin alone she is the host's voice (0.707 vs 0.511); against
    the video's own evidence she is not. The host's own held-out utterance passes."""
    import importlib.util
    import sys

    shared_fixture("audio/librispeech/long")
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "bench_speakers_broadcast.py"
    spec = importlib.util.spec_from_file_location("bench_speakers_broadcast", path)
    bench = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(spec.name, bench)  # its dataclasses look their module up
    spec.loader.exec_module(bench)  # type: ignore[union-attr]
    voices_ = bench.load_voices()
    models, config = SpeakerModels.load(), SegmentationConfig()
    for condition, found in (("absent", False), ("clean", True)):
        d = bench.build_dialogue(voices_, 4, condition)
        enrollment = embed_enrollment(d.enrollment, models, config)
        result = segment_signal(d.audio, enrollment, models, config,
                                enrollment_wav=d.enrollment)
        assert (HOST_NOT_FOUND not in result.verdicts) == found, (condition, result.evidence)
        assert (result.evidence.relative >= config.host_evidence) == found
        if not found:  # the margin alone would have named her the host
            assert segment_signal(d.audio, enrollment, models, config).verdicts == ()
