"""The `segment_speakers` stage: one video's audio -> its `clips` partition (paper IV-A)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from prefect import get_run_logger, task

from storage_schemas import files, get_table, io
from storage_schemas.core import ids
from storage_schemas.core.settings import Settings
from storage_schemas.core.vocab import GUEST, HOST, HOST_NOT_FOUND, OTHER, ROLES, SPEAKERS
from tasks.audio.speakers.config import SegmentationConfig
from tasks.audio.speakers.embedders import SpeakerModels, shared_models
from tasks.audio.speakers.enrollment import embed_enrollment, load_enrollment
from tasks.audio.speakers.segment import Segmentation, segment_signal
from tasks.audio.speakers.turns import NON_SPEECH, OVERLAP, Turn
from tasks.core.caching import stage_cache
from tasks.core.retries import transient_only

CLIPS = get_table("clips")
SEGMENTATIONS = get_table("segmentations")

DROP_OTHER = ("not the host or a guest (a third voice, or laughter, applause or music unlike "
              "every voice of the video)")
DROP_NON_SPEECH = ("not speech: a loud sound the VAD does not call speech (laughter, applause, "
                   "music), cut out of the turns around it")
DROP_OVERLAP = ("overlap: a change of speaker with no pause, where both people are likely heard "
                "at once (overlap_guard_s either side of the cut)")
DROP_HOST_NOT_FOUND = ("host not found: no voice in this video is clearly the enrolled host's "
                       "(check [host_enrollment], or the host is absent)")
DROP_LATER_GUEST = ("a second or later guest: the pose and learning stages pair the host with "
                    "one guest")


def clip_id(video_id: str, index: int) -> str:
    return ids.clip_id(video_id, index)


def clip_rows(show: str, video_id: str, turns: Sequence[Turn], config: SegmentationConfig,
              verdicts: Sequence[str] = ()) -> list[dict[str, object]]:
    """Rows of the `clips` table: every turn, the ones not to learn from dropped with a reason.

    Dropped: loud non-speech sounds, third voices, the stretches either side of a change with
    no pause (overlap), every clip of a video whose host was not found, the second and later
    guests' turns (kept apart in `speaker`), and turns shorter than `min_clip_s`.
    """
    rows = []
    for index, turn in enumerate(turns):
        reason = None
        if turn.reason == NON_SPEECH:
            reason = DROP_NON_SPEECH
        elif turn.speaker == OTHER:
            reason = DROP_OTHER
        elif turn.reason == OVERLAP:
            reason = DROP_OVERLAP
        elif HOST_NOT_FOUND in verdicts:
            reason = DROP_HOST_NOT_FOUND
        elif turn.speaker not in ROLES:
            reason = DROP_LATER_GUEST
        elif turn.duration_s < config.min_clip_s:
            reason = (f"shorter than min_clip_s ({turn.duration_s:.2f} s < "
                      f"{config.min_clip_s:.2f} s)")
        rows.append(CLIPS.row(
            show=show, video_id=video_id, clip_id=clip_id(video_id, index), clip_index=index,
            start_s=turn.start_s, end_s=turn.end_s, speaker=turn.speaker,
            confidence=turn.confidence, source="estimated", kept=reason is None,
            drop_reason=reason))
    return rows


def segmentation_row(show: str, video_id: str, result: Segmentation,
                     config: SegmentationConfig) -> dict[str, object]:
    """The video's row of `segmentations`: its voices, the host's evidence, the verdicts."""
    voices = result.voices
    sims = sorted(voices.enrollment_similarity, reverse=True) if voices else []
    speech = sum(t.duration_s for t in result.turns)
    return SEGMENTATIONS.row(
        show=show, video_id=video_id, guests=config.guests,
        n_voices=len(voices.roles) if voices else 0,
        voices=", ".join(f"{role} {seconds:.1f} s" for role, seconds in sorted(
            zip(voices.roles, voices.seconds, strict=True),
            key=lambda v: (SPEAKERS.index(v[0]), -v[1]))) if voices else "",
        host_similarity=sims[0] if sims else None,
        host_margin=sims[0] - sims[1] if len(sims) > 1 else None,
        speech_s=speech, verdicts="; ".join(result.verdicts) or None)


def write_clips(show: str, video_id: str, rows: Sequence[dict[str, object]] | object,
                settings: Settings) -> io.WriteResult:
    """The one writer of `clips`: replace one video's speaker turns (this stage owns the table).

    The Synth Show's ground-truth mode writes its known turns through here too.
    """
    return io.write_partition("clips", rows, settings, show=show, video_id=video_id)


def write_segmentation(show: str, video_id: str, row: dict[str, object],
                       settings: Settings) -> io.WriteResult:
    """The one writer of `segmentations`: replace one video's verdict row."""
    return io.write_partition("segmentations", [row], settings, show=show, video_id=video_id)


def remove_clips(show: str, video_id: str, settings: Settings) -> int:
    """Remove a withdrawn video's clips and its verdict row; clip rows removed."""
    io.delete_where("segmentations", settings, show=show, video_id=video_id)
    return io.delete_where("clips", settings, show=show, video_id=video_id)


@dataclass(frozen=True)
class VideoSegmentation:
    """One video's `clips` rows and `segmentations` row."""

    clips: list[dict[str, object]]
    segmentation: dict[str, object]
    verdicts: tuple[str, ...]


def segment_video(show: str, video_id: str, samples: np.ndarray, enrollment_wav: np.ndarray,
                  models: SpeakerModels, config: SegmentationConfig) -> VideoSegmentation:
    """The `clips` rows and the `segmentations` row of one video."""
    enrollment = embed_enrollment(enrollment_wav, models, config)
    result = segment_signal(np.ascontiguousarray(samples, dtype=np.float32), enrollment, models,
                            config, guests=config.guests, enrollment_wav=enrollment_wav)
    return VideoSegmentation(clip_rows(show, video_id, result.turns, config, result.verdicts),
                             segmentation_row(show, video_id, result, config), result.verdicts)


@task(name="segment_speakers", retry_condition_fn=transient_only,
      retries=1, retry_delay_seconds=[5],
      **stage_cache(files=("audio_path", "enrollment_path")))
def segment_speakers(show: str, video_id: str, audio_path: str, enrollment_path: str,
                     enrollment_span: tuple[float, float] | None,
                     config: SegmentationConfig, settings: Settings) -> io.WriteResult:
    """Stage: cut one video at every change of speaker -> its `clips` and `segmentations`.

    Returns what was written to `clips`; a video-level verdict is logged as a warning.
    """
    # files.local: the copies on this machine of what other tasks wrote (object-store roots)
    samples = np.load(files.local(settings, audio_path), mmap_mode="r")
    enrollment = load_enrollment(str(files.local(settings, enrollment_path)), enrollment_span)
    video = segment_video(show, video_id, samples, enrollment, shared_models(config.embedder),
                          config)
    result = write_clips(show, video_id, video.clips, settings)
    write_segmentation(show, video_id, video.segmentation, settings)
    rows = video.clips
    kept = [r for r in rows if r["kept"]]
    logger = get_run_logger()
    logger.info("%s/%s: %d clips (%d host, %d guest kept; %d dropped); voices: %s", show,
                video_id, len(rows), sum(r["speaker"] == HOST for r in kept),
                sum(r["speaker"] == GUEST for r in kept), len(rows) - len(kept),
                video.segmentation["voices"])
    for verdict in video.verdicts:
        logger.warning("%s/%s: %s (voices: %s; host similarity %s, margin %s)", show, video_id,
                       verdict, video.segmentation["voices"],
                       _fmt(video.segmentation["host_similarity"]),
                       _fmt(video.segmentation["host_margin"]))
    return result


def _fmt(value: object) -> str:
    return "n/a" if value is None else f"{float(value):.3f}"  # type: ignore[arg-type]
