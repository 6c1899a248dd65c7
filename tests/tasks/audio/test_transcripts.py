"""Caption parsers on hand-written files in YouTube's real formats, and words -> clips."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from storage_schemas.core.errors import InputError
from tasks.audio.captions import (
    caption_format,
    normalize_token,
    parse_captions,
    parse_json3,
    parse_srt,
    parse_vtt,
)
from tasks.audio.transcripts import ClipSpan, assign_words

# YouTube auto-caption json3 (as served with fmt=json3): a window event, word events whose segs
# carry tOffsetMs relative to tStartMs, and "aAppend" newline events.
JSON3_AUTO = {
    "wireMagic": "pb3",
    "pens": [{}],
    "wsWinStyles": [{}, {"mhModeHint": 2, "juJustifCode": 0, "sdScrollDir": 3}],
    "wpWinPositions": [{}, {"apPoint": 6, "ahHorPos": 20, "avVerPos": 100, "rcRows": 2,
                            "ccCols": 40}],
    "events": [
        {"tStartMs": 0, "dDurationMs": 5040, "id": 1, "wpWinPosId": 1, "wsWinStyleId": 1},
        {"tStartMs": 160, "dDurationMs": 3120, "wWinId": 1, "segs": [
            {"utf8": "Hello", "acAsrConf": 0},
            {"utf8": " everybody", "tOffsetMs": 400, "acAsrConf": 0},
            {"utf8": " welcome", "tOffsetMs": 1120, "acAsrConf": 0}]},
        {"tStartMs": 2070, "dDurationMs": 1210, "wWinId": 1, "aAppend": 1,
         "segs": [{"utf8": "\n"}]},
        {"tStartMs": 2080, "dDurationMs": 2960, "wWinId": 1, "segs": [
            {"utf8": "[Applause]"},
            {"utf8": " to", "tOffsetMs": 800, "acAsrConf": 0},
            {"utf8": " the", "tOffsetMs": 960, "acAsrConf": 0},
            {"utf8": " show!", "tOffsetMs": 1200, "acAsrConf": 0}]},
    ],
}

# Uploaded (manual) captions in json3: whole lines, no word offsets.
JSON3_MANUAL = {"wireMagic": "pb3", "events": [
    {"tStartMs": 1000, "dDurationMs": 2000, "segs": [{"utf8": "Thank you so much."}]},
]}

# YouTube auto-caption WebVTT: rolling cues, inline <time><c> word times, 10 ms repeat cues.
VTT_YOUTUBE = """WEBVTT
Kind: captions
Language: en

00:00:00.160 --> 00:00:02.070 align:start position:0%
<SPACE>
hello<00:00:00.560><c> everybody</c><00:00:01.280><c> welcome</c>

00:00:02.070 --> 00:00:02.080 align:start position:0%
hello everybody welcome
<SPACE>

00:00:02.080 --> 00:00:05.040 align:start position:0%
hello everybody welcome
[Applause]<00:00:02.880><c> to</c><00:00:03.040><c> the</c><00:00:03.280><c> show</c>

00:00:05.040 --> 00:00:05.050 align:start position:0%
[Applause] to the show
<SPACE>
""".replace("<SPACE>", " ")  # YouTube writes lines holding one space

VTT_PLAIN = """WEBVTT

1
00:00:01.000 --> 00:00:03.000
It's a <i>great</i> day,

2
00:00:03.500 --> 00:00:04.500
&gt;&gt; Isn't it?
"""

SRT = """1
00:00:01,000 --> 00:00:02,000
Good evening!

2
00:00:02,500 --> 00:00:04,500
How are
you doing?
"""

VTT_SYNTH = """WEBVTT

00:00:00.500 --> 00:00:01.700
<v Host>Welcome <00:00:00.900>back <00:00:01.300>everyone

00:00:02.000 --> 00:00:03.000
<v Guest>Thanks <00:00:02.600>Jim
"""


def test_json3_word_offsets_are_absolute_times() -> None:
    words = parse_json3(json.dumps(JSON3_AUTO))
    assert [w.word for w in words] == ["hello", "everybody", "welcome", "to", "the", "show"]
    assert [w.start_s for w in words] == pytest.approx([0.16, 0.56, 1.28, 2.88, 3.04, 3.28])
    assert words[0].end_s == pytest.approx(0.56)  # ends where the next word begins
    assert words[2].end_s == pytest.approx(2.08)  # the event's last word: next event start
    assert words[-1].raw == "show!"
    assert not any(w.approximate for w in words)


def test_json3_without_offsets_spreads_words_over_the_event() -> None:
    words = parse_json3(json.dumps(JSON3_MANUAL))
    assert [w.word for w in words] == ["thank", "you", "so", "much"]
    assert all(w.approximate for w in words)
    assert words[0].start_s == pytest.approx(1.0)
    assert words[-1].end_s == pytest.approx(3.0)
    assert all(a.end_s == pytest.approx(b.start_s) for a, b in zip(words, words[1:], strict=False))


def test_youtube_vtt_uses_inline_times_and_skips_repeated_lines() -> None:
    words = parse_vtt(VTT_YOUTUBE)
    assert [w.word for w in words] == ["hello", "everybody", "welcome", "to", "the", "show"]
    assert [w.start_s for w in words] == pytest.approx([0.16, 0.56, 1.28, 2.88, 3.04, 3.28])
    assert words[2].end_s == pytest.approx(2.07)  # cue end
    assert not any(w.approximate for w in words)


def test_youtube_vtt_and_json3_agree() -> None:
    a = [(w.word, round(w.start_s, 3)) for w in parse_vtt(VTT_YOUTUBE)]
    b = [(w.word, round(w.start_s, 3)) for w in parse_json3(json.dumps(JSON3_AUTO))]
    assert a == b


def test_plain_vtt_is_cue_level_and_approximate() -> None:
    words = parse_vtt(VTT_PLAIN)
    assert [w.word for w in words] == ["it's", "a", "great", "day", "isn't", "it"]
    assert all(w.approximate for w in words)
    assert words[0].start_s == pytest.approx(1.0) and words[3].end_s == pytest.approx(3.0)
    assert words[4].start_s == pytest.approx(3.5)


def test_srt_multiline_cue() -> None:
    words = parse_srt(SRT)
    assert [w.word for w in words] == ["good", "evening", "how", "are", "you", "doing"]
    assert words[2].start_s == pytest.approx(2.5) and words[-1].end_s == pytest.approx(4.5)
    assert all(w.approximate for w in words)


def test_synth_vtt_voices_and_word_times() -> None:
    words = parse_vtt(VTT_SYNTH)
    assert [(w.word, w.speaker) for w in words] == [
        ("welcome", "host"), ("back", "host"), ("everyone", "host"),
        ("thanks", "guest"), ("jim", "guest")]
    assert [w.start_s for w in words] == pytest.approx([0.5, 0.9, 1.3, 2.0, 2.6])
    assert words[2].end_s == pytest.approx(1.7)


@pytest.mark.parametrize(("raw", "word"), [
    ("Hello,", "hello"), ("DON'T", "don't"), ("\u2018quoted\u2019", "quoted"),
    ("&amp;", ""), ("...", ""), ("rock-n-roll", "rock-n-roll"), ("2019.", "2019"),
])
def test_normalize_token(raw: str, word: str) -> None:
    assert normalize_token(raw) == word


def test_format_detection_and_errors(tmp_path: Path) -> None:
    (tmp_path / "a.json3").write_text(json.dumps(JSON3_AUTO))
    (tmp_path / "b.vtt").write_text(VTT_YOUTUBE)
    (tmp_path / "c.vtt").write_text(VTT_SYNTH)
    (tmp_path / "d.srt").write_text(SRT)
    assert [caption_format(tmp_path / n) for n in ("a.json3", "b.vtt", "c.vtt", "d.srt")] == \
        ["json3", "vtt", "synth", "srt"]
    assert len(parse_captions(tmp_path / "a.json3")) == 6
    (tmp_path / "bad.vtt").write_text("not a caption file")
    with pytest.raises(InputError, match="bad.vtt.*WEBVTT"):
        parse_captions(tmp_path / "bad.vtt")
    (tmp_path / "bad.json3").write_text("{}")
    with pytest.raises(InputError, match="json3"):
        parse_captions(tmp_path / "bad.json3")
    with pytest.raises(InputError, match="not found"):
        parse_captions(tmp_path / "missing.srt")


def test_assign_words_by_midpoint_with_per_clip_index() -> None:
    words = parse_json3(json.dumps(JSON3_AUTO))
    clips = [ClipSpan("v-c0001", 2.0, 6.0, "guest"), ClipSpan("v-c0000", 0.0, 1.0, "host")]
    rows = assign_words(words, clips, "show", "v", "json3")
    got = [(r["clip_id"], r["word_index"], r["word"], r["speaker"]) for r in rows]
    # "welcome" (1.28-2.08, midpoint 1.68) falls in no clip and is left out
    assert got == [("v-c0000", 0, "hello", "host"), ("v-c0000", 1, "everybody", "host"),
                   ("v-c0001", 0, "to", "guest"), ("v-c0001", 1, "the", "guest"),
                   ("v-c0001", 2, "show", "guest")]


# The Synth Show's writer (tasks/sources/synth_show/media.py): `<start><c>word</c><end>` per
# word, so a word's true end is known, not only the next word's start.
VTT_SYNTH_WITH_ENDS = """WEBVTT
Kind: captions
Language: en

00:00:00.575 --> 00:00:01.194
<v Host><00:00:00.575><c>have</c><00:00:00.745> <00:00:00.811><c>you</c><00:00:00.914> \
<00:00:00.915><c>ever</c><00:00:01.194></v>

00:00:01.900 --> 00:00:02.400
<v Guest><00:00:01.900><c>Never!</c><00:00:02.400></v>
"""


def test_synth_vtt_word_end_stamps() -> None:
    words = parse_vtt(VTT_SYNTH_WITH_ENDS)
    assert [(w.word, w.start_s, w.end_s, w.speaker) for w in words] == [
        ("have", 0.575, 0.745, "host"), ("you", 0.811, 0.914, "host"),
        ("ever", 0.915, 1.194, "host"), ("never", 1.9, 2.4, "guest")]
    assert not any(w.approximate for w in words)


class FakeAsr:
    """Test double of tasks.audio.asr.AsrBackend: two words at fixed times."""

    name = "fake"

    def transcribe(self, samples, sample_rate):
        from tasks.audio.captions import CaptionWord

        return [CaptionWord(0.5, 0.9, "Hi", "hi"), CaptionWord(2.5, 2.9, "there", "there")]


def _clips(settings) -> None:
    from storage_schemas import io
    from tasks.audio.speakers import SegmentationConfig, Turn, clip_rows

    turns = [Turn(0.0, 2.0, "host", 0.9), Turn(2.0, 4.0, "guest", 0.9),
             Turn(4.0, 4.5, "host", 0.9)]
    io.write_partition("clips", clip_rows("s", "v", turns, SegmentationConfig()), settings,
                       show="s", video_id="v")


def test_transcribe_video_without_captions_or_asr_keeps_clips_without_words(settings) -> None:
    from storage_schemas import io, views
    from tasks.audio.transcripts import transcribe_video

    _clips(settings)
    result = transcribe_video("s", "v", settings, None, None)
    assert result.source is None and result.words.rows == 0
    clips = io.read("clips", settings, show="s", video_id="v").sort("clip_index")
    assert clips["kept"].to_list() == [True, True, False]  # unchanged: short clip dropped
    assert io.table_version("clips", settings) == 0  # transcribe never writes clips
    assert not views.clip_status(settings).collect()["has_words"].any()


def test_transcribe_video_with_captions_or_asr_marks_has_words(settings, tmp_path: Path) -> None:
    import numpy as np

    from storage_schemas import io, views
    from tasks.audio.decode import Audio
    from tasks.audio.transcripts import transcribe_video

    _clips(settings)
    asr = transcribe_video("s", "v", settings, None, None, FakeAsr(), Audio(np.zeros(16000)))
    assert asr.source == "asr" and asr.clips_with_words == 2
    words = io.read("words", settings, show="s", video_id="v")
    assert set(words["source"]) == {"asr"} and not words["approximate"].any()

    captions = tmp_path / "v.srt"
    captions.write_text(SRT)
    srt = transcribe_video("s", "v", settings, str(captions), "srt")
    assert srt.source == "srt" and srt.words.rows == 6
    clips = views.clip_status(settings).sort("clip_index").collect()
    # "doing" (spread to ~4.1-4.5 s) falls in the last clip; the rewrite replaced the ASR words
    assert clips["has_words"].to_list() == [True, True, True]
    assert set(io.read("words", settings, show="s", video_id="v")["source"]) == {"srt"}
