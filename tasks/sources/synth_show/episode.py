"""Rendered episodes: mp4 + VTT + host enrollment + ground truth per episode, cached by hash.

Layout of one episode folder (``<out_dir>/<video_id>/``)::

    <video_id>.mp4          H.264 640x360 25 fps + AAC mono
    <video_id>.vtt          WebVTT sidecar (same stem: local-file ingestion picks it up)
    host_enrollment.wav     the host's voice saying other text (speaker identification)
    truth.json              turns, words, gesture events, personas, scene, meta
    truth_arrays.npz        channels, landmarks, keypoints_2d/3d, visibility per frame
    episode.json            written last: config hash + file hashes (the cache record)

An episode whose episode.json exists, names the same config hash and whose files all exist is
not regenerated. The renderer runs in `workers` processes; the main process encodes.
"""

from __future__ import annotations

import json
import logging
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from storage_schemas.core.errors import ConfigError
from storage_schemas.layout import validate_id
from tasks.audio.speech import fresh_process_context
from tasks.core.processes import owned_pool
from tasks.core.progress import Progress
from tasks.sources.synth_show.config import SynthShowConfig
from tasks.sources.synth_show.ground_truth import (
    TRUTH_ARRAYS,
    TRUTH_JSON,
    EpisodeTruth,
    file_sha256,
    generate_truth,
    write_truth,
)
from tasks.sources.synth_show.media import vtt_text, write_mp4, write_wav
from tasks.sources.synth_show.render import render_frames

log = logging.getLogger(__name__)

MANIFEST = "episode.json"
ENROLLMENT = "host_enrollment.wav"
CHUNK_FRAMES = 25  # frames per render task: one second, small enough to keep both cores busy


@dataclass(frozen=True)
class EpisodeFiles:
    """Where one generated episode lives."""

    video_id: str
    config_hash: str
    folder: Path
    video: Path
    captions: Path
    enrollment: Path
    truth_json: Path
    truth_arrays: Path
    manifest: Path

    @classmethod
    def at(cls, folder: Path, video_id: str, config_hash: str) -> EpisodeFiles:
        folder = Path(folder)
        return cls(video_id, config_hash, folder, folder / f"{video_id}.mp4",
                   folder / f"{video_id}.vtt", folder / ENROLLMENT, folder / TRUTH_JSON,
                   folder / TRUTH_ARRAYS, folder / MANIFEST)

    @property
    def data_files(self) -> tuple[Path, ...]:
        return (self.video, self.captions, self.enrollment, self.truth_json, self.truth_arrays)

    def is_complete(self) -> bool:
        """True when episode.json names this config hash and every file it lists exists."""
        if not self.manifest.exists():
            return False
        try:
            record = json.loads(self.manifest.read_text())
        except json.JSONDecodeError:
            return False
        return record.get("config_hash") == self.config_hash and all(
            p.exists() for p in self.data_files)


def _render_chunk(truth_scene, channels: np.ndarray, schedule: np.ndarray | None = None,
                  panels: tuple | None = None, third: np.ndarray | None = None) -> np.ndarray:
    frames, _ = render_frames(truth_scene, channels, schedule, panels, third)
    return frames


def _chunk_args(truth: EpisodeTruth, s: int) -> tuple:
    """What `_render_chunk` needs for frames [s, s + CHUNK_FRAMES) of the episode."""
    part = slice(s, s + CHUNK_FRAMES)
    views = truth.views
    third = None if truth.third_channels is None else truth.third_channels[part]
    return (truth.scene, truth.channels[part], None if views is None else views.schedule[part],
            None if views is None else views.panels, third)


def _rendered(truth: EpisodeTruth, pool: ProcessPoolExecutor | None, workers: int
              ) -> Iterator[np.ndarray]:
    """Frames in order; at most 2 chunks per worker in flight (bounded memory)."""
    starts = range(0, truth.n_frames, CHUNK_FRAMES)
    if pool is None:
        for s in starts:
            yield from _render_chunk(*_chunk_args(truth, s))
        return
    pending: deque[Future] = deque()
    todo = iter(starts)
    for s in todo:
        pending.append(pool.submit(_render_chunk, *_chunk_args(truth, s)))
        if len(pending) >= 2 * workers:
            break
    while pending:
        frames = pending.popleft().result()
        nxt = next(todo, None)
        if nxt is not None:
            pending.append(pool.submit(_render_chunk, *_chunk_args(truth, nxt)))
        yield from frames


def _counted(frames: Iterator[np.ndarray], progress: Progress) -> Iterator[np.ndarray]:
    for frame in frames:
        progress.advance(1)
        yield frame


def episode_files(config: SynthShowConfig, index: int, out_dir: Path) -> EpisodeFiles:
    """Where episode `index` of `config` lives under the show folder `out_dir`."""
    video_id = config.video_id(index)
    return EpisodeFiles.at(Path(out_dir) / validate_id(video_id, "video_id"), video_id,
                           config.episode_hash(index))


def generate_episode(config: SynthShowConfig, index: int, out_dir: Path, workers: int = 2,
                     _pool: ProcessPoolExecutor | None = None) -> EpisodeFiles:
    """Render episode `index` into `out_dir/<video_id>/` (a cache hit returns at once)."""
    if workers < 0:
        raise ConfigError(f"workers must be >= 0 (0 renders in this process), got {workers}")
    files = episode_files(config, index, out_dir)
    if files.is_complete():
        log.info("episode %s: cached (config %s)", files.video_id, files.config_hash)
        return files
    files.folder.mkdir(parents=True, exist_ok=True)
    files.manifest.unlink(missing_ok=True)  # invalid until every file is rewritten
    truth = generate_truth(config, index)
    write_truth(truth, files.folder)
    write_wav(files.enrollment, truth.enrollment, truth.sample_rate)
    temp_vtt = files.captions.with_name(f".tmp-{files.captions.name}")
    temp_vtt.write_text(vtt_text(truth.words))
    temp_vtt.replace(files.captions)
    # Frames rendered, in the run log and a Prefect progress artifact (tasks/core/progress.py).
    progress = Progress(f"render {files.video_id}", total=truth.n_frames, unit="frames")
    if workers == 0 or _pool is not None:
        frames = _counted(_rendered(truth, _pool, max(workers, 1)), progress)
        write_mp4(files.video, frames, truth.audio, truth.sample_rate, truth.fps,
                  config.width, config.height, config.crf)
    else:
        with owned_pool(workers, fresh_process_context()) as pool:
            write_mp4(files.video, _counted(_rendered(truth, pool, workers), progress),
                      truth.audio, truth.sample_rate, truth.fps, config.width, config.height,
                      config.crf)
    progress.close()
    record = {
        "video_id": files.video_id, "show": config.show, "index": index,
        "config_hash": files.config_hash, "n_frames": truth.n_frames,
        "duration_s": truth.duration_s,
        "files": {p.name: file_sha256(p) for p in files.data_files},
    }
    temp = files.manifest.with_name(f".tmp-{MANIFEST}")
    temp.write_text(json.dumps(record, indent=1, sort_keys=True))
    temp.replace(files.manifest)
    log.info("episode %s: %d frames rendered", files.video_id, truth.n_frames)
    return files


def generate_show(config: SynthShowConfig, out_dir: Path, workers: int = 2
                  ) -> list[EpisodeFiles]:
    """All `config.n_episodes` episodes under `out_dir` (cached ones are not regenerated)."""
    out = []
    todo = [i for i in range(config.n_episodes)
            if not episode_files(config, i, out_dir).is_complete()]
    pool = owned_pool(workers, fresh_process_context()) if todo and \
        workers > 0 else None
    try:
        for i in tqdm(range(config.n_episodes), desc=f"synth show {config.show}", unit="episode",
                      disable=None):
            out.append(generate_episode(config, i, out_dir, workers, _pool=pool))
    finally:
        if pool is not None:
            pool.shutdown()
    return out
