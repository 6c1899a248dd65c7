"""A rendered 10 s episode: the acceptance checks on the real files."""

from __future__ import annotations

import dataclasses
import re
import wave
from pathlib import Path

import av
import numpy as np
import pytest

from tasks.audio.captions import parse_captions
from tasks.sources.synth_show import generate_episode, generate_show, read_truth
from tasks.sources.synth_show.render import MASK_IDS, render_frames

pytestmark = pytest.mark.slow

CUE = re.compile(r"^(\d\d:\d\d:\d\d\.\d{3}) --> (\d\d:\d\d:\d\d\.\d{3})$")
VOICE = re.compile(r"^<v (Host|Guest)>(.*)</v>$")
WORD = re.compile(r"<(\d\d:\d\d:\d\d\.\d{3})><c>([^<]+)</c><(\d\d:\d\d:\d\d\.\d{3})>")


def _seconds(stamp: str) -> float:
    h, m, s = stamp.split(":")
    return int(h) * 3600 + int(m) * 60 + float(s)


def _decode(path: Path) -> np.ndarray:
    with av.open(str(path)) as container:
        return np.stack([f.to_ndarray(format="rgb24") for f in container.decode(video=0)])


def test_mp4_has_250_frames_at_640x360_and_audio(rendered_episode) -> None:
    with av.open(str(rendered_episode.video)) as container:
        video, audio = container.streams.video[0], container.streams.audio[0]
        assert (video.codec_context.name, audio.codec_context.name) == ("h264", "aac")
        assert audio.codec_context.channels == 1
        assert float(video.average_rate) == 25.0
        rate = audio.codec_context.sample_rate
        frames = [f for f in container.decode(video=0)]
    assert len(frames) == 250
    assert {(f.width, f.height) for f in frames} == {(640, 360)}
    with av.open(str(rendered_episode.video)) as container:
        samples = sum(f.samples for f in container.decode(audio=0))
    assert samples / rate == pytest.approx(10.0, abs=0.1)


def test_vtt_parses_and_every_word_is_inside_its_speakers_turn(rendered_episode) -> None:
    truth = read_truth(rendered_episode.folder).document
    lines = rendered_episode.captions.read_text().splitlines()
    assert lines[0] == "WEBVTT"
    cues = []
    for i, line in enumerate(lines):
        match = CUE.match(line)
        if match:
            voice = VOICE.match(lines[i + 1])
            assert voice, lines[i + 1]
            words = [(_seconds(a), w, _seconds(b)) for a, w, b in WORD.findall(voice.group(2))]
            assert words
            cues.append((_seconds(match.group(1)), _seconds(match.group(2)),
                         voice.group(1).lower(), words))
    assert sum(len(c[3]) for c in cues) == len(truth["words"])
    for start, end, speaker, words in cues:
        turns = [t for t in truth["turns"] if t["speaker"] == speaker
                 and t["start_s"] <= start and end <= t["end_s"]]
        assert len(turns) == 1, (start, end, speaker)
        for w_start, _, w_end in words:
            assert start <= w_start < w_end <= end
    # the project's own caption reader gets exactly the truth's words back
    parsed = parse_captions(rendered_episode.captions)
    assert [(w.word, w.start_s, w.end_s, w.speaker) for w in parsed] == [
        (w["text"], pytest.approx(w["start_s"], abs=1e-9), pytest.approx(w["end_s"], abs=1e-9),
         w["speaker"]) for w in truth["words"]]


def test_enrollment_is_the_host_voice(rendered_episode) -> None:
    with wave.open(str(rendered_episode.enrollment)) as sample:
        assert sample.getnchannels() == 1 and sample.getsampwidth() == 2
        assert sample.getnframes() / sample.getframerate() > 5.0


def test_ground_truth_joints_land_on_the_rendered_person(rendered_episode, short_truth) -> None:
    loaded = read_truth(rendered_episode.folder)
    truth = short_truth  # the fast path's truth of the same episode: the renderer's input
    np.testing.assert_array_equal(truth.keypoints_2d, loaded.arrays["keypoints_2d"])
    picks = np.arange(0, truth.n_frames, 10)
    frames, masks = render_frames(truth.scene, truth.channels[picks])
    decoded = _decode(rendered_episode.video)[picks]
    # the mp4 shows these frames (H.264 at crf 20: PSNR well above 30 dB)
    mse = np.mean((decoded.astype(float) - frames.astype(float)) ** 2)
    assert 10 * np.log10(255**2 / mse) > 30
    for role_index, role in enumerate(("host", "guest")):
        xy = truth.keypoints_2d[picks, role_index] * [640, 360]  # (n, 12, 2)
        cols = np.clip(xy[..., 0].astype(int), 0, 639)
        rows = np.clip(xy[..., 1].astype(int), 0, 359)
        owner = masks[np.arange(len(picks))[:, None], rows, cols]
        assert np.all(owner == MASK_IDS[role]), np.argwhere(owner != MASK_IDS[role])


def test_same_seed_same_episode_and_the_cache(rendered_episode, short_config, tmp_path) -> None:
    stamp = rendered_episode.video.stat().st_mtime_ns
    cached = generate_episode(short_config, 0, rendered_episode.folder.parent, workers=2)
    assert cached == rendered_episode and cached.video.stat().st_mtime_ns == stamp
    again = generate_episode(short_config, 0, tmp_path, workers=2)
    for a, b in ((rendered_episode.truth_json, again.truth_json),
                 (rendered_episode.truth_arrays, again.truth_arrays),
                 (rendered_episode.captions, again.captions),
                 (rendered_episode.enrollment, again.enrollment)):
        assert a.read_bytes() == b.read_bytes(), a.name
    assert np.array_equal(_decode(rendered_episode.video), _decode(again.video))


def test_a_changed_config_regenerates_and_a_show_reuses_its_episodes(short_config,
                                                                    tmp_path) -> None:
    # small and short: this test is about the cache, not the pictures
    config = dataclasses.replace(short_config, n_episodes=1, min_duration_s=8.0,
                                 max_duration_s=8.0, turn_max_s=4.0, width=320, height=180,
                                 focal_px=300.0)
    (first,) = generate_show(config, tmp_path, workers=0)
    stamp = first.video.stat().st_mtime_ns
    (same,) = generate_show(dataclasses.replace(config, n_episodes=1), tmp_path, workers=0)
    assert same.video.stat().st_mtime_ns == stamp
    changed = generate_episode(dataclasses.replace(config, crf=28), 0, tmp_path, workers=0)
    assert changed.config_hash != first.config_hash
    assert changed.video.stat().st_mtime_ns != stamp
    first.truth_json.unlink()
    (repaired,) = generate_show(config, tmp_path, workers=0)  # a missing file: regenerated
    assert repaired.truth_json.exists()
