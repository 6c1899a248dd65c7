"""The `segment_speakers` stage: one video's audio -> its `clips` partition (paper IV-A)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from prefect import get_run_logger, task

from storage_schemas import io
from storage_schemas.core import ids
from storage_schemas.core.settings import Settings
from storage_schemas.core.vocab import GUEST, HOST, OTHER
from tasks.audio.speakers.config import SegmentationConfig
from tasks.audio.speakers.embedders import SpeakerModels, shared_models
from tasks.audio.speakers.enrollment import embed_enrollment, load_enrollment
from tasks.audio.speakers.segment import segment_audio
from tasks.audio.speakers.turns import Turn
from tasks.core.caching import stage_cache
from tasks.core.retries import transient_only

DROP_OTHER = "a third voice (neither host nor guest)"


def clip_id(video_id: str, index: int) -> str:
    return ids.clip_id(video_id, index)


def clip_rows(show: str, video_id: str, turns: Sequence[Turn],
              config: SegmentationConfig) -> list[dict[str, object]]:
    """Rows of the `clips` table; third voices and too-short turns are kept but dropped."""
    rows = []
    for index, turn in enumerate(turns):
        reason = None
        if turn.speaker == OTHER:
            reason = DROP_OTHER
        elif turn.duration_s < config.min_clip_s:
            reason = (f"shorter than min_clip_s ({turn.duration_s:.2f} s < "
                      f"{config.min_clip_s:.2f} s)")
        rows.append({
            "show": show, "video_id": video_id, "clip_id": clip_id(video_id, index),
            "clip_index": index, "start_s": turn.start_s, "end_s": turn.end_s,
            "speaker": turn.speaker, "confidence": turn.confidence, "source": "estimated",
            "kept": reason is None, "drop_reason": reason,
        })
    return rows


def write_clips(show: str, video_id: str, rows: Sequence[dict[str, object]] | object,
                settings: Settings) -> io.WriteResult:
    """The one writer of `clips`: replace one video's speaker turns (this stage owns the table).

    The Synth Show's ground-truth mode writes its known turns through here too.
    """
    return io.write_partition("clips", rows, settings, show=show, video_id=video_id)


def remove_clips(show: str, video_id: str, settings: Settings) -> int:
    """Remove a withdrawn video's clips (one commit); rows removed."""
    return io.delete_where("clips", settings, show=show, video_id=video_id)


def segment_video(show: str, video_id: str, samples: np.ndarray, enrollment_wav: np.ndarray,
                  models: SpeakerModels, config: SegmentationConfig) -> list[dict[str, object]]:
    """The `clips` rows of one video."""
    enrollment = embed_enrollment(enrollment_wav, models, config)
    turns = segment_audio(np.ascontiguousarray(samples, dtype=np.float32), enrollment, models,
                          config)
    return clip_rows(show, video_id, turns, config)


@task(name="segment_speakers", retry_condition_fn=transient_only,
      retries=1, retry_delay_seconds=[5],
      **stage_cache(files=("audio_path", "enrollment_path")))
def segment_speakers(show: str, video_id: str, audio_path: str, enrollment_path: str,
                     enrollment_span: tuple[float, float] | None,
                     config: SegmentationConfig, settings: Settings) -> io.WriteResult:
    """Stage: cut one video at every change of speaker -> its `clips` partition."""
    samples = np.load(audio_path, mmap_mode="r")
    rows = segment_video(show, video_id, samples, load_enrollment(enrollment_path,
                                                                  enrollment_span),
                         shared_models(), config)
    result = write_clips(show, video_id, rows, settings)
    kept = [r for r in rows if r["kept"]]
    get_run_logger().info("%s/%s: %d clips (%d host, %d guest kept; %d dropped)", show,
                          video_id, len(rows), sum(r["speaker"] == HOST for r in kept),
                          sum(r["speaker"] == GUEST for r in kept), len(rows) - len(kept))
    return result
