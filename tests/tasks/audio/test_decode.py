"""decode_audio: 16 kHz mono float32 from mp4/wav; clear reasons for unusable inputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from storage_schemas.core.errors import InputError
from tasks.audio.decode import AUDIO_FILE, decode_audio_file, decode_to_file
from tests.tasks.media_factory import make_mp4, make_wav


def test_mp4_decodes_to_16k_mono_float32(tmp_path: Path) -> None:
    audio = decode_audio_file(make_mp4(tmp_path / "v.mp4", seconds=2.0, tone_hz=440.0))
    assert audio.sample_rate == 16_000 and audio.samples.dtype == np.float32
    assert audio.samples.ndim == 1
    assert audio.duration_s == pytest.approx(2.0, abs=0.1)
    spectrum = np.abs(np.fft.rfft(audio.samples[4000:20000]))
    assert np.fft.rfftfreq(16000, 1 / 16000)[spectrum.argmax()] == pytest.approx(440, abs=2)


def test_wav_at_other_rate_is_resampled_and_span_is_cut(tmp_path: Path) -> None:
    t = np.arange(44_100 * 3) / 44_100
    wav = make_wav(tmp_path / "a.wav", 0.5 * np.sin(2 * np.pi * 300 * t), sample_rate=44_100)
    audio = decode_audio_file(wav)
    assert audio.duration_s == pytest.approx(3.0, abs=0.01)
    part = decode_audio_file(wav, start_s=1.0, end_s=2.5)
    assert part.duration_s == pytest.approx(1.5, abs=0.01)


@pytest.mark.parametrize(("make", "reason"), [
    (lambda p: make_mp4(p, audio=False), "has no audio stream"),
    (lambda p: p.write_bytes(b"just some text, not media"), "not a readable media file"),
    (lambda p: p.write_bytes(make_mp4(p.with_name("full.mp4")).read_bytes()[:2500]),
     "not a readable media file|corrupt or truncated|no samples"),
])
def test_unusable_inputs_say_why(tmp_path: Path, make, reason: str) -> None:
    path = tmp_path / "bad.mp4"
    make(path)
    with pytest.raises(InputError, match=reason) as caught:
        decode_audio_file(path)
    assert "bad.mp4" in str(caught.value)


def test_decode_to_file_writes_npy_or_returns_the_reason(tmp_path: Path, settings) -> None:
    ok = decode_to_file("s", "v1", str(make_mp4(tmp_path / "v.mp4")), settings)
    assert ok.ok and Path(ok.audio_path).name == AUDIO_FILE
    assert np.load(ok.audio_path).dtype == np.float32
    assert ok.load().duration_s == pytest.approx(ok.duration_s)
    bad = decode_to_file("s", "v2", str(make_mp4(tmp_path / "m.mp4", audio=False)), settings)
    assert not bad.ok and "no audio stream" in bad.error and bad.audio_path is None
