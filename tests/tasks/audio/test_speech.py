"""espeak-ng speech: word timings, reproducibility in a fresh process, errors."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from storage_schemas.core.errors import ConfigError, InputError
from tasks.audio.speech import Utterance, fresh_process_context, speaker, trim_silence

TEXT = "so tell me, how many dogs did you have?"
Request = tuple[str, str, int, int]  # text, voice, rate (words/min), pitch


def _requests() -> list[Request]:
    return [(TEXT, "en-us+m3", 165, 45), ("yes, exactly.", "en+f3", 175, 60)]


def _say_all(requests: list[Request]) -> list[Utterance]:
    return [speaker().say(*r) for r in requests]


def speak_isolated(requests: list[Request]) -> list[Utterance]:
    """Speak in a fresh process, as generate_truth does for an episode."""
    with ProcessPoolExecutor(1, mp_context=fresh_process_context()) as pool:
        return pool.submit(_say_all, requests).result()


def test_words_carry_ordered_times_inside_the_audio() -> None:
    host, guest = speak_isolated(_requests())
    assert [w.text for w in host.words] == TEXT.replace(",", "").rstrip("?").split()
    assert [w.text for w in guest.words] == ["yes", "exactly"]
    for utterance in (host, guest):
        starts = np.array([w.start_s for w in utterance.words])
        ends = np.array([w.end_s for w in utterance.words])
        assert np.all(ends > starts)
        assert np.all(starts[1:] >= ends[:-1] - 1e-9)  # words do not overlap
        assert ends[-1] <= utterance.duration_s + 1e-9
        assert utterance.sample_rate == 22050
        assert np.abs(utterance.samples).max() > 0.05  # it actually speaks


def test_voices_differ_in_pitch() -> None:
    host, guest = speak_isolated([(TEXT, "en-us+m3", 165, 45), (TEXT, "en+f3", 165, 60)])

    def zero_crossings_per_s(x: np.ndarray) -> float:
        return float(np.sum(np.diff(np.sign(x)) != 0)) / (len(x) / 22050)

    assert zero_crossings_per_s(guest.samples) > zero_crossings_per_s(host.samples)


def test_same_script_gives_the_same_samples_in_a_fresh_process() -> None:
    first, second = speak_isolated(_requests()), speak_isolated(_requests())
    for a, b in zip(first, second, strict=True):
        assert np.array_equal(a.samples, b.samples)
        assert a.words == b.words


def test_trim_silence_starts_at_the_first_word() -> None:
    (host,) = speak_isolated(_requests()[:1])
    trimmed = trim_silence(host)
    assert trimmed.words[0].start_s == 0.0
    assert trimmed.duration_s == pytest.approx(trimmed.words[-1].end_s, abs=1e-4)


def test_unknown_voice_and_non_ascii_text_are_refused() -> None:
    with pytest.raises(ConfigError, match="voice"):
        speak_isolated([("hello", "no-such-voice", 160, 50)])
    with pytest.raises(InputError, match="ASCII"):
        speaker().say("caf\u00e9", "en-us+m3")


def test_a_second_engine_in_one_process_is_refused_not_hung() -> None:
    from tasks.audio.speech import Speaker

    speaker()  # this process's engine
    with pytest.raises(InputError, match="use speaker"):
        Speaker()
    assert speaker().say("still here", "en-us+m3").words[0].text == "still"
