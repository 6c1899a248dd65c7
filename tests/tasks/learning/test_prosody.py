"""Prosody per step (tasks/learning/prosody.py) and the prosody-input model that reads it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from models.config import PROSODY_DIM
from storage_schemas import layout
from tasks.audio.decode import AUDIO_FILE, SAMPLE_RATE
from tasks.learning.prosody import video_prosody, window_prosody
from tasks.learning.sample_sets import load_samples, predict_all
from tasks.learning.served_model import load_network
from tasks.learning.train import model_config, train
from tests.models.factories import SPLIT_OF_VIDEO, write_samples
from tests.tasks.learning.test_train import SMALL


def _tone(hz: float, seconds: float, amplitude: float) -> np.ndarray:
    t = np.arange(int(seconds * SAMPLE_RATE)) / SAMPLE_RATE
    return (amplitude * np.sin(2 * np.pi * hz * t)).astype(np.float32)


def test_each_step_gets_its_energy_voicing_and_pitch_relative_to_the_video():
    # 0.4 s silence, 0.8 s at 120 Hz, 0.8 s at 240 Hz (one octave up) and louder
    audio = np.concatenate([np.zeros(int(0.4 * SAMPLE_RATE), np.float32),
                            _tone(120, 0.8, 0.1), _tone(240, 0.8, 0.4)])
    steps = window_prosody(video_prosody(audio), 0.0, n_steps=7)
    assert steps.shape == (7, PROSODY_DIM)
    known, energy, voiced, pitch = steps.T
    assert known[:5].tolist() == [1.0] * 5 and known[5:].tolist() == [0.0, 0.0]  # 2.0 s
    assert voiced[0] < 0.2 and voiced[2] > 0.8 and voiced[4] > 0.8  # silence is not voiced
    assert energy[0] < energy[2] < energy[4]
    assert abs((pitch[4] - pitch[2]) - 1.0) < 0.05  # one octave = 12 semitones / 12
    assert np.count_nonzero(steps[5:]) == 0  # after the sound: unknown, all zero


def test_a_prosody_model_reads_the_sound_of_the_windows_videos(settings):
    write_samples(settings, kinds=("speaking",), per_video=4)
    plain = load_samples(settings, "tiny", "speaking", "vector", "both")
    assert plain["train"].prosody is None  # loaded only when asked for
    # one training video has decoded sound, the others none
    video = next(iter(SPLIT_OF_VIDEO))
    folder = Path(layout.media_dir(settings, "tiny", video))
    folder.mkdir(parents=True)
    rng = np.random.default_rng(0)
    np.save(folder / AUDIO_FILE, (0.1 * rng.standard_normal(60 * SAMPLE_RATE)).astype(
        np.float32) + _tone(150, 60, 0.2))
    data = load_samples(settings, "tiny", "speaking", "vector", "both", prosody=True)
    known = torch.cat([s.prosody[..., 0] for s in data.values()])
    assert known.any() and not known.all()
    ids = [i for s in data.values() for i in s.sample_ids]
    with_sound = {i for i, k in zip(ids, known.any(dim=1).tolist(), strict=True) if k}
    assert with_sound and all(i.startswith(f"{video}-") for i in with_sound)

    config = dataclasses.replace(SMALL, model=model_config(hidden_size=16, prosody=True),
                                 max_epochs=2)
    result = train(settings, "tiny", "speaking", "vector", "both", config)
    network = load_network(result.model_uri)
    assert network.config.prosody
    batch = data["train"].take(torch.arange(4))
    louder = dataclasses.replace(batch, prosody=batch.prosody + 0.5)
    assert not torch.allclose(predict_all(network, batch), predict_all(network, louder))
    silent = dataclasses.replace(batch, prosody=torch.zeros_like(batch.prosody))
    torch.testing.assert_close(  # served from text: the prosody is unknown, zero
        predict_all(network, silent),
        network.generate(batch.word_vectors, batch.word_mask))
