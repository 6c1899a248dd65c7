"""Training-data throughput: Word2Vec CBOW training and sample building on a synthetic show.

Run: .venv/bin/python tests/benchmarks/bench_samples.py [--videos 4] [--minutes 5]
Each video: one clip per 20 s turn (host/guest alternating), 25 fps poses for both people
(one method), 2.5 words/s from a 2,000-word vocabulary. Prints `RESULT name=value unit`.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from storage_schemas import io
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import FPS, FRAME_DIM
from tasks.learning.samples import SampleConfig, build_samples
from tasks.learning.word_vectors import WordVectorConfig, train_word_vectors

SHOW = "bench"
TURN_S = 20.0
WORDS_PER_S = 2.5


def write_show(settings: Settings, n_videos: int, minutes: float, seed: int = 0) -> int:
    rng = np.random.default_rng(seed)
    vocabulary = [f"w{i}" for i in range(2000)]
    zipf = 1.0 / np.arange(1, len(vocabulary) + 1)
    zipf /= zipf.sum()
    n_frames_total = 0
    for v in range(n_videos):
        video_id = f"bench{v:03d}"
        clips, words, poses = [], [], []
        for c in range(int(minutes * 60 / TURN_S)):
            clip_id = f"{video_id}-c{c:04d}"
            speaker = ("host", "guest")[c % 2]
            start, end = c * TURN_S, (c + 1) * TURN_S
            clips.append({"show": SHOW, "video_id": video_id, "clip_id": clip_id,
                          "clip_index": c, "start_s": start, "end_s": end, "speaker": speaker,
                          "confidence": 1.0, "source": "ground_truth", "has_words": True,
                          "kept": True, "drop_reason": None, "n_frames": None,
                          "two_person_fraction": None})
            n_words = int(TURN_S * WORDS_PER_S)
            times = np.sort(rng.uniform(start, end - 0.3, n_words))
            for i, (t, w) in enumerate(zip(times, rng.choice(vocabulary, n_words, p=zipf),
                                           strict=True)):
                words.append({"show": SHOW, "video_id": video_id, "clip_id": clip_id,
                              "word_index": i, "word": str(w), "raw": str(w), "start_s": t,
                              "end_s": t + 0.3, "speaker": speaker, "source": "synth",
                              "approximate": False})
            frames = np.arange(int(start * FPS), int(end * FPS))
            n_frames_total += len(frames)
            for role in ("host", "guest"):
                feats = rng.standard_normal((len(frames), FRAME_DIM)).astype(np.float32)
                poses.extend({"method": "vector", "show": SHOW, "video_id": video_id,
                              "clip_id": clip_id, "frame": int(f), "time_s": f / FPS,
                              "role": role, "speaking": role == speaker, "features": feat,
                              "theta": 0.0, "valid": True, "flags": 0, "stats_id": None}
                             for f, feat in zip(frames, feats, strict=True))
        io.write_partition("clips", clips, settings, show=SHOW, video_id=video_id)
        io.write_partition("words", words, settings, show=SHOW, video_id=video_id)
        io.write_partition("poses_normalized", poses, settings, method="vector", show=SHOW,
                           video_id=video_id)
    return n_frames_total


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--videos", type=int, default=4)
    parser.add_argument("--minutes", type=float, default=5.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as root:
        settings = Settings(data_root=root)
        n_frames = write_show(settings, args.videos, args.minutes)
        t0 = time.perf_counter()
        word_model = train_word_vectors(settings, SHOW, WordVectorConfig())
        t_words = time.perf_counter() - t0
        t0 = time.perf_counter()
        result = build_samples(settings, SHOW, word_model, SampleConfig(methods=("vector",)))
        t_samples = time.perf_counter() - t0
    print(f"RESULT word2vec_train_tokens={word_model.n_tokens} tokens")
    print(f"RESULT word2vec_train_time={t_words:.2f} s")
    print(f"RESULT word2vec_throughput={word_model.n_tokens * 20 / t_words:.0f} "
          "token-epochs/s")
    print(f"RESULT samples_built={result.total} samples")
    print(f"RESULT samples_video_minutes={args.videos * args.minutes:.0f} min")
    print(f"RESULT samples_build_time={t_samples:.2f} s")
    print(f"RESULT samples_frame_throughput={n_frames / t_samples:.0f} frames/s")
    print(f"RESULT samples_throughput={result.total / t_samples:.0f} samples/s")


if __name__ == "__main__":
    main()
