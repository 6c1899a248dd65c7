"""Prosody per step: the pitch and energy of the speech in each 0.4 s step of a window.

Beyond the paper, whose models read only the words (V). Speech stress is heard as well as
read: a louder, higher syllable is where a beat falls. A prosody-input model
(`Seq2SeqConfig.prosody`) reads, for every step of its window, `PROSODY_DIM` features taken from
the video's decoded sound (`<data root>/media/<show>/<video_id>/audio-16k.npy`, the file the
speaker segmentation decodes, tasks/audio/decode.py):

0. whether the step's audio is known (1) or not (0: a video without decoded sound, such as the
   Synth Show's fast-mode episodes, which are never rendered; every other feature is 0 then);
1. energy: the mean frame level in the step relative to the video's loud speech (its 95th
   percentile frame level), in units of 20 dB, clipped to [-3, 1];
2. the voiced fraction of the step's 10 ms frames;
3. pitch: the mean F0 of the step's voiced frames in semitones relative to the video's median
   voiced F0, divided by 12 (0 without a voiced frame).

F0 is librosa's YIN (de Cheveigné and Kawahara 2002) over 64 ms frames every 10 ms, between 60
and 400 Hz; a frame is voiced when its level is within 30 dB of the loud speech and its F0
inside that range. librosa is already a dependency (the voice embedder's mel filters), and YIN
is its fast estimator (pYIN is ~10x slower for the same frames).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl
import torch
from torch import Tensor

from models.config import PROSODY_DIM
from storage_schemas import layout
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import FPS, FRAMES_PER_STEP, MAX_STEPS
from tasks.audio.decode import AUDIO_FILE, SAMPLE_RATE

HOP_S = 0.01  # one prosody frame every 10 ms
FMIN_HZ, FMAX_HZ = 60.0, 400.0
SPEECH_RANGE_DB = 30.0  # a frame this far below the loud speech is not speech
STEP_S = FRAMES_PER_STEP / FPS  # 0.4 s


@dataclass(frozen=True)
class VideoProsody:
    """Frame-level prosody of one video's sound, one frame every `HOP_S` from 0 s."""

    energy: np.ndarray  # (n,) level relative to the loud speech, / 20 dB
    voiced: np.ndarray  # (n,) bool
    pitch: np.ndarray  # (n,) semitones / 12 relative to the median voiced F0; 0 unvoiced


def video_prosody(samples: np.ndarray, sample_rate: int = SAMPLE_RATE) -> VideoProsody:
    """Frame-level energy, voicing and pitch of mono `samples` (float, [-1, 1])."""
    import librosa

    y = np.asarray(samples, dtype=np.float32)
    hop = int(round(HOP_S * sample_rate))
    frame = 4 * hop  # the level of 40 ms around each frame
    if len(y) < 1024:
        empty = np.zeros(0)
        return VideoProsody(empty, empty.astype(bool), empty)
    rms = librosa.feature.rms(y=y, frame_length=frame, hop_length=hop)[0]
    level = 20.0 * np.log10(rms + 1e-5)
    f0 = librosa.yin(y, fmin=FMIN_HZ, fmax=FMAX_HZ, sr=sample_rate, frame_length=1024,
                     hop_length=hop)
    n = min(len(level), len(f0), len(y) // hop)  # frames centred inside the sound
    level, f0 = level[:n], f0[:n]
    loud = float(np.percentile(level, 95))
    voiced = ((level > loud - SPEECH_RANGE_DB) & (f0 > FMIN_HZ * 1.05)
              & (f0 < FMAX_HZ * 0.95))
    pitch = np.zeros(n)
    if voiced.any():
        pitch[voiced] = np.log2(f0[voiced] / np.median(f0[voiced]))  # octaves = semitones / 12
    return VideoProsody(np.clip((level - loud) / 20.0, -3.0, 1.0), voiced, pitch)


def window_prosody(video: VideoProsody, start_s: float, n_steps: int = MAX_STEPS) -> np.ndarray:
    """(n_steps, PROSODY_DIM) features of the steps of a window starting at `start_s`."""
    out = np.zeros((n_steps, PROSODY_DIM), dtype=np.float32)
    for step in range(n_steps):
        lo = int(round((start_s + step * STEP_S) / HOP_S))
        hi = int(round((start_s + (step + 1) * STEP_S) / HOP_S))
        if lo >= len(video.energy) or hi <= lo:
            continue
        voiced = video.voiced[lo:hi]
        out[step, 0] = 1.0
        out[step, 1] = float(video.energy[lo:hi].mean())
        out[step, 2] = float(voiced.mean())
        out[step, 3] = float(video.pitch[lo:hi][voiced].mean()) if voiced.any() else 0.0
    return out


def sample_prosody(settings: Settings, show: str, frame: pl.DataFrame) -> Tensor:
    """(N, 7, PROSODY_DIM) float32 per `samples` row (its video's sound from its `start_s`);
    all zero for a video without decoded sound."""
    out = np.zeros((len(frame), MAX_STEPS, PROSODY_DIM), dtype=np.float32)
    videos: dict[str, VideoProsody | None] = {}
    for row, (video_id, start_s) in enumerate(frame.select("video_id", "start_s").iter_rows()):
        if video_id not in videos:
            path = Path(layout.media_dir(settings, show, video_id)) / AUDIO_FILE
            videos[video_id] = video_prosody(np.load(path)) if path.is_file() else None
        video = videos[video_id]
        if video is not None:
            out[row] = window_prosody(video, start_s)
    return torch.from_numpy(out)
