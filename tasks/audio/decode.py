"""Decode a video's (or audio file's) sound to 16 kHz mono float32 with PyAV.

PyAV ships its own ffmpeg libraries, so no ffmpeg binary is needed. A file without an audio
stream, a truncated file or something that is not media at all raises `InputError` saying which
file and why; the stage task records that reason instead of stopping the build.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from prefect import get_run_logger, task

from storage_schemas import files, layout
from storage_schemas.core.errors import InputError
from storage_schemas.core.settings import Settings
from tasks.core.caching import FileOutput, stage_cache
from tasks.core.retries import transient_only

SAMPLE_RATE = 16_000
AUDIO_FILE = "audio-16k.npy"


@dataclass(frozen=True)
class Audio:
    """Decoded mono samples in [-1, 1] at `sample_rate`."""

    samples: np.ndarray  # (N,) float32
    sample_rate: int = SAMPLE_RATE

    @property
    def duration_s(self) -> float:
        return len(self.samples) / self.sample_rate

    def slice(self, start_s: float, end_s: float) -> np.ndarray:
        lo = max(int(round(start_s * self.sample_rate)), 0)
        hi = min(int(round(end_s * self.sample_rate)), len(self.samples))
        return self.samples[lo:hi]


def decode_audio_file(path: str | Path, sample_rate: int = SAMPLE_RATE,
                      start_s: float | None = None, end_s: float | None = None) -> Audio:
    """All (or [start_s, end_s) of) the first audio stream of `path`, resampled to mono."""
    import av

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file; check the manifest source or re-run download")
    try:
        container = av.open(str(path))
    except av.error.FFmpegError as exc:
        raise InputError(f"{path}: not a readable media file ({exc}); remove it from the "
                         "sources or replace it with an mp4/wav") from None
    with container:
        if not container.streams.audio:
            raise InputError(f"{path}: has no audio stream, so speakers cannot be segmented; "
                             "use a copy of the video with sound")
        stream = container.streams.audio[0]
        resampler = av.AudioResampler(format="flt", layout="mono", rate=sample_rate)
        if start_s:
            container.seek(int(start_s / stream.time_base), stream=stream, backward=True)
        chunks: list[np.ndarray] = []
        first_time: float | None = None
        try:
            for frame in container.decode(stream):
                if first_time is None and frame.time is not None:
                    first_time = float(frame.time)
                if end_s is not None and frame.time is not None and frame.time >= end_s:
                    break
                for out in resampler.resample(frame):
                    chunks.append(out.to_ndarray().reshape(-1))
            for out in resampler.resample(None):
                chunks.append(out.to_ndarray().reshape(-1))
        except av.error.FFmpegError as exc:
            raise InputError(f"{path}: audio is corrupt or truncated ({exc}); download it "
                             "again (delete the file so download fetches a fresh copy)") from None
    samples = np.concatenate(chunks).astype(np.float32) if chunks else np.zeros(0, np.float32)
    if start_s is not None or end_s is not None:
        offset = (start_s or 0.0) - (first_time or 0.0)
        lo = max(int(round(offset * sample_rate)), 0)
        hi = None if end_s is None else lo + int(round((end_s - (start_s or 0.0)) * sample_rate))
        samples = samples[lo:hi]
    if samples.size == 0:
        raise InputError(f"{path}: the audio stream decoded to no samples (empty or truncated "
                         "file); download it again")
    return Audio(np.clip(samples, -1.0, 1.0), sample_rate)


@dataclass(frozen=True)
class DecodedAudio:
    """Where a video's 16 kHz mono samples were written, or why they could not be decoded."""

    show: str
    video_id: str
    media_path: str
    audio_path: str | None
    duration_s: float | None
    error: str | None = None
    written: FileOutput | None = None  # the .npy under the data root (the cache record's output)

    @property
    def ok(self) -> bool:
        return self.error is None

    def audio_file(self, settings: Settings) -> str | None:
        """The samples' file under `settings`' data root (a cached result may come from a
        data root that was copied or moved here since)."""
        return self.written.local(settings) if self.written is not None else self.audio_path

    def load(self) -> Audio:
        """The samples (memory-mapped); decoded again from the media if the file went away."""
        if self.audio_path is None:
            raise InputError(f"{self.show}/{self.video_id}: audio was not decoded: {self.error}")
        path = Path(self.audio_path)
        if not path.is_file():
            return decode_audio_file(self.media_path)
        return Audio(np.load(path, mmap_mode="r"))


def decode_to_file(show: str, video_id: str, media_path: str, settings: Settings) -> DecodedAudio:
    """Decode a video's audio into the media folder as .npy; a bad input is returned, not raised."""
    try:
        # files.local: another machine's copy of the video under an object-store root
        audio = decode_audio_file(str(files.local(settings, media_path)))
    except InputError as exc:
        return DecodedAudio(show, video_id, media_path, None, None, str(exc))
    folder = Path(layout.media_dir(settings, show, video_id))
    folder.mkdir(parents=True, exist_ok=True)
    target = folder / AUDIO_FILE
    temp = target.with_suffix(".tmp.npy")
    np.save(temp, audio.samples)
    temp.replace(target)  # atomic: a killed decode never leaves a half file under the name
    return DecodedAudio(show, video_id, media_path, str(target), audio.duration_s,
                        written=FileOutput.of(settings, target))


@task(name="decode_audio", retry_condition_fn=transient_only,
      retries=1, retry_delay_seconds=[5],
      **stage_cache(files=("media_path",)))
def decode_audio(show: str, video_id: str, media_path: str, settings: Settings) -> DecodedAudio:
    """Stage: a video's sound as 16 kHz mono float32 (no audio / truncated -> the reason)."""
    result = decode_to_file(show, video_id, media_path, settings)
    logger = get_run_logger()
    if result.ok:
        logger.info("%s/%s: %.1f s of audio", show, video_id, result.duration_s)
    else:
        logger.warning("%s/%s: %s", show, video_id, result.error)
    return result
