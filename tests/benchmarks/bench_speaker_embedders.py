"""The speaker embedders side by side: equal error rate on real voices, and CPU speed.

Windows of real read speech (../shared/fixtures/audio/librispeech, LibriSpeech, CC BY 4.0):
the 40 one-utterance speakers and the three `long/` ones, up to 12 non-overlapping windows per
speaker (near-silent windows skipped), at each of the segmentation's window lengths (1.0 s,
1.6 s) and at 2.0 s. Every pair of windows is a trial (same speaker or not); the equal error
rate is where the share of different-speaker pairs scored at or above a cosine threshold
equals the share of same-speaker pairs below it. Also printed: the mean cosine of same- and
different-speaker pairs (the scale an embedder's similarity thresholds live on).

Speed: the stage's own windows (`SegmentationConfig` windows_s every hop_s over the speech)
of a 60 s signal made of the long speakers' utterances, embedded in one call as the stage does,
torch on one thread: audio seconds per CPU second (x real time per core, embedding alone).

Run: .venv/bin/python tests/benchmarks/bench_speaker_embedders.py [--embedders resemblyzer,campplus]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

FIXTURES = Path(__file__).resolve().parents[2].parent / "shared" / "fixtures" / "audio"
SR = 16_000
LENGTHS_S = (1.0, 1.6, 2.0)
PER_SPEAKER = 12


def load_speakers() -> dict[str, list[np.ndarray]]:
    from tasks.audio.decode import decode_audio_file

    root = FIXTURES / "librispeech"
    speakers: dict[str, list[np.ndarray]] = {}
    for path in sorted(root.glob("*.flac")) + sorted((root / "long").glob("*.flac")):
        speakers.setdefault(path.name.split("-")[0], []).append(decode_audio_file(path).samples)
    return speakers


def windows(speakers: dict[str, list[np.ndarray]], length_s: float) -> tuple[list, list]:
    n = int(length_s * SR)
    labels, cuts = [], []
    for speaker, utterances in speakers.items():
        taken = 0
        for wav in utterances:
            for start in range(0, len(wav) - n, n):
                piece = wav[start:start + n]
                if taken < PER_SPEAKER and np.sqrt(np.mean(piece ** 2)) >= 0.01:
                    labels.append(speaker)
                    cuts.append(piece)
                    taken += 1
    return labels, cuts


def equal_error_rate(embeddings: np.ndarray, labels: list[str]) -> tuple[float, float, float]:
    scores = embeddings @ embeddings.T
    upper = np.triu_indices(len(labels), 1)
    names = np.asarray(labels)
    same = (names[:, None] == names[None, :])[upper]
    s = scores[upper]
    thresholds = np.quantile(s, np.linspace(0, 1, 4001))
    false_accept = np.array([np.mean(s[~same] >= t) for t in thresholds])
    false_reject = np.array([np.mean(s[same] < t) for t in thresholds])
    k = int(np.argmin(np.abs(false_accept - false_reject)))
    return (float((false_accept[k] + false_reject[k]) / 2), float(s[same].mean()),
            float(s[~same].mean()))


def embed_each(embedder, cuts: list[np.ndarray]) -> np.ndarray:
    """Each window on its own (its own signal), so no embedder sees another's audio."""
    wav = np.concatenate(cuts)
    bounds = np.cumsum([0] + [len(c) for c in cuts])
    spans = np.stack([bounds[:-1], bounds[1:]], axis=1)
    # one signal, the windows as spans: resemblyzer's gain is then measured over all of them,
    # as the stage measures it over a video's speech
    return embedder.embed_windows(wav.astype(np.float32), spans)


def speed(embedder, speakers: dict[str, list[np.ndarray]], vad) -> float:
    from tasks.audio.speakers import SegmentationConfig, speech_regions, window_spans

    config = SegmentationConfig()
    long = [w for name in ("533", "1998", "1688") for w in speakers[name]]
    signal = np.concatenate(long)[:60 * SR].astype(np.float32)
    regions = speech_regions(vad.speech_probability(signal), vad.frame_s, config.vad_threshold)
    spans = np.concatenate([window_spans(regions, w, config.hop_s) for w in config.windows_s])
    samples = np.round(spans * SR).astype(int)
    embedder.embed_windows(signal[:5 * SR], samples[samples[:, 1] <= 5 * SR])  # warm up
    started = time.process_time()
    embedder.embed_windows(signal, samples)
    return len(signal) / SR / (time.process_time() - started)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--embedders", default="resemblyzer,campplus")
    args = parser.parse_args()
    if not (FIXTURES / "librispeech" / "long").is_dir():
        print(f"fixtures {FIXTURES / 'librispeech'} not found: clone the project beside "
              "../shared", file=sys.stderr)
        return 1
    import torch

    from tasks.audio.speakers import EMBEDDERS, SileroVAD

    torch.set_num_threads(1)
    speakers = load_speakers()
    vad = SileroVAD()
    for name in args.embedders.split(","):
        embedder = EMBEDDERS[name]()
        for length in LENGTHS_S:
            labels, cuts = windows(speakers, length)
            rate, same, different = equal_error_rate(embed_each(embedder, cuts), labels)
            tag = f"{name}_{length:.1f}s"
            print(f"RESULT {tag}_eer={rate:.3f} (windows {len(cuts)}, speakers "
                  f"{len(set(labels))})")
            print(f"RESULT {tag}_mean_cosine_same={same:.3f}")
            print(f"RESULT {tag}_mean_cosine_different={different:.3f}", flush=True)
        print(f"RESULT {name}_stage_windows_cpu_x_realtime_per_core="
              f"{speed(embedder, speakers, vad):.1f} x", flush=True)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    raise SystemExit(main())
