"""The ingest stages as Prefect tasks on a real conversation: a local mp4 made from the real
two-speaker sample with VTT captions from its transcript -> videos, clips, words; a rerun is
all cache hits; a bad video is recorded and the others go on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest
from prefect import flow

from flows.runtime import flow_environment
from storage_schemas import io, views
from storage_schemas.core.settings import Settings
from tasks.audio.decode import decode_audio, decode_audio_file
from tasks.audio.speakers import SegmentationConfig, segment_speakers
from tasks.audio.transcripts import transcribe
from tasks.sources.download import download, write_videos
from tasks.sources.manifest import ShowManifest, enrollment_input
from tests.helpers import shared_fixture
from tests.tasks.media_factory import make_mp4

pytestmark = pytest.mark.slow


def _vtt_from_stm(stm: Path) -> str:
    """Plain WebVTT cues (utterance-level times) from the STM reference transcript."""
    cues = ["WEBVTT", ""]
    for line in stm.read_text().splitlines():
        _, _, _, start, end, *words = line.split()
        cues += [f"00:00:{float(start):06.3f} --> 00:00:{float(end):06.3f}", " ".join(words), ""]
    return "\n".join(cues)


@pytest.fixture
def show_dir(tmp_path: Path) -> Path:
    wav = decode_audio_file(shared_fixture("audio/sample.wav")).samples
    videos = tmp_path / "videos"
    make_mp4(videos / "sample.mp4", wav=wav, size=(32, 32), fps=5)
    (videos / "sample.vtt").write_text(_vtt_from_stm(shared_fixture("audio/sample.stm")))
    make_mp4(videos / "silent.mp4", seconds=1.0, audio=False, size=(32, 32), fps=5)
    (tmp_path / "show.toml").write_text("""
[show]
name = "phone"
host = "Diane"
host_side = "left"
[host_enrollment]
video = "sample"
start_s = 10.57
end_s = 14.49
[[sources]]
files = "videos/*.mp4"
""")
    return tmp_path


@flow
def ingest(manifest: ShowManifest, settings: Settings) -> dict[str, list[str]]:
    """A minimal ingest flow (orchestration owns the real one): just the stages in order."""
    rows = [download(manifest.name, s, settings) for s in manifest.sources]
    ok = [r for r in rows if r["status"] == "ok"]
    audio_states = [decode_audio(manifest.name, r["video_id"], r["media_path"], settings,
                                 return_state=True) for r in ok]
    audio = [s.result() for s in audio_states]
    write_videos(manifest.name, rows, settings,
                 audio_errors={a.video_id: a.error for a in audio if not a.ok})
    path, span = enrollment_input(manifest, rows)
    states: dict[str, list[str]] = {"decode": [s.name for s in audio_states]}
    for a, row in zip(audio, ok, strict=True):
        if not a.ok:
            continue
        seg = segment_speakers(manifest.name, a.video_id, a.audio_path, path, span,
                               SegmentationConfig(), settings, return_state=True)
        words = transcribe(manifest.name, a.video_id, seg.result(), row["captions_path"],
                           row["captions_format"], settings, return_state=True)
        states.setdefault("segment", []).append(seg.name)
        states.setdefault("transcribe", []).append(words.name)
    return states


def test_ingest_stages_on_the_real_sample(prefect_harness, show_dir: Path,
                                          settings: Settings) -> None:
    manifest = ShowManifest.load(show_dir / "show.toml")
    with flow_environment(settings):
        first = ingest(manifest, settings)
        again = ingest(manifest, settings)
    assert first == {"decode": ["Completed", "Completed"], "segment": ["Completed"],
                     "transcribe": ["Completed"]}
    assert again == {"decode": ["Cached", "Cached"], "segment": ["Cached"],
                     "transcribe": ["Cached"]}

    videos = {r["video_id"]: r for r in io.read("videos", settings, show="phone").to_dicts()}
    assert videos["sample"]["status"] == "ok"
    assert videos["silent"]["status"] == "failed"
    assert "no audio stream" in videos["silent"]["error"]

    clips = io.read("clips", settings, show="phone", video_id="sample").sort("clip_index")
    assert clips.height >= 6
    assert set(clips["speaker"]) <= {"host", "guest", "other"}
    at_12s = clips.filter((clips["start_s"] <= 12.0) & (clips["end_s"] > 12.0))
    at_25s = clips.filter((clips["start_s"] <= 25.0) & (clips["end_s"] > 25.0))
    assert at_12s["speaker"].to_list() == ["host"]  # Diane: "This is Diane in New Jersey"
    assert at_25s["speaker"].to_list() == ["guest"]  # Sheila: "they all call me a Yankee"
    assert np.all(np.diff(clips["start_s"].to_numpy()) > 0)
    # the stage's verdict on the whole video: two voices, the host clearly found
    verdict = io.read("segmentations", settings, show="phone", video_id="sample").row(
        0, named=True)
    assert verdict["n_voices"] == 2 and verdict["guests"] == 1
    assert verdict["verdicts"] is None
    assert verdict["host_margin"] > 0.1 and verdict["voices"].startswith("host")

    words = io.read("words", settings, show="phone", video_id="sample")
    assert words.height > 60 and words["approximate"].all() and set(words["source"]) == {"vtt"}
    yankee = words.filter(words["word"] == "yankee")
    assert yankee["speaker"].to_list() == ["guest"]
    with_words = set(words["clip_id"])
    status = views.clip_status(settings).filter(pl.col("video_id") == "sample").sort(
        "clip_index").collect()
    assert status.filter(status["has_words"])["clip_id"].to_list() == \
        [c for c in clips["clip_id"] if c in with_words]
