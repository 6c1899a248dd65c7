"""Speaker-change segmentation on the real two-speaker sample (../shared/fixtures/audio).

Enrolls speaker90 (the host here) from one of its own turns, segments the 30 s conversation
and scores it against sample.rttm: frame label accuracy over single-speaker speech, boundary
precision/recall/F1 at ±0.5 s, and speed as multiples of real time by wall clock and by CPU
time (models loaded beforehand, torch on one thread). Then the same on Synth Show episodes
(speech and turns from the generator's fast path, no rendering), scored against its truth.
The sample holds only ~20 s of scored speech (one 0.5 s "Hello?" is 2.5 points of accuracy), so
it is also scored on crops of itself (start 0-14 s, end 22-30 s) to show how much the number
moves with the context: crop_label_accuracy_mean / _min.
Run: .venv/bin/python tests/benchmarks/bench_speakers.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

FIXTURES = Path(__file__).resolve().parents[2].parent / "shared" / "fixtures" / "audio"
# speaker90's longest turn as the RTTM marks it, up to where speaker91 starts again; its first
# 0.46 s overlap the end of speaker91's "Neither did I" (from 11.03 s: the same labels).
ENROLL_TURN = (10.57, 14.49)
REPEATS = 5
SYNTH_EPISODES = 3
CROP_STARTS = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0)
CROP_ENDS = (22.0, 26.0, None)  # None: to the end


def synth_scores(models, config) -> list:
    """Scores on generated episodes (espeak-ng speech at its own rate, resampled to 16 kHz)."""
    from math import gcd

    from scipy.signal import resample_poly

    from tasks.audio.speakers import (
        ReferenceTurn,
        embed_enrollment,
        score_segmentation,
        segment_audio,
    )
    from tasks.sources.synth_show import SynthShowConfig, generate_truths

    show = SynthShowConfig(n_episodes=SYNTH_EPISODES, min_duration_s=30, max_duration_s=60)
    scores = []
    for truth in generate_truths(show, range(SYNTH_EPISODES)):
        g = gcd(16_000, truth.sample_rate)

        def to_16k(x, g=g, rate=truth.sample_rate):
            return resample_poly(x, 16_000 // g, rate // g).astype("float32")

        enrollment = embed_enrollment(to_16k(truth.enrollment), models, config)
        turns = segment_audio(to_16k(truth.audio), enrollment, models, config)
        reference = [ReferenceTurn(t.start_s, t.end_s, t.speaker) for t in truth.turns]
        scores.append(score_segmentation(turns, reference, {"host": "host", "guest": "guest"}))
    return scores


def crop_scores(audio, reference, enrollment, models, config) -> list[float]:
    """Label accuracy on crops of the sample, each scored against the reference inside it."""
    from tasks.audio.speakers import ReferenceTurn, Turn, score_segmentation, segment_audio

    names = {"speaker90": "host", "speaker91": "guest"}
    scores = []
    for start in CROP_STARTS:
        for end in CROP_ENDS:
            end = audio.duration_s if end is None else end
            turns = [Turn(t.start_s + start, t.end_s + start, t.speaker, t.confidence)
                     for t in segment_audio(audio.slice(start, end), enrollment, models, config)]
            inside = [ReferenceTurn(max(t.start_s, start), min(t.end_s, end), t.speaker)
                      for t in reference if t.end_s > start and t.start_s < end]
            scores.append(score_segmentation(turns, inside, names).label_accuracy)
    return scores


def main() -> int:
    from tasks.audio.decode import decode_audio_file
    from tasks.audio.speakers import (
        SegmentationConfig,
        SpeakerModels,
        embed_enrollment,
        read_rttm,
        score_segmentation,
        segment_audio,
    )

    wav_path, rttm_path = FIXTURES / "sample.wav", FIXTURES / "sample.rttm"
    if not wav_path.exists():
        print(f"fixture {wav_path} not found: clone the project beside ../shared", file=sys.stderr)
        return 1
    config = SegmentationConfig()
    audio = decode_audio_file(wav_path)
    models = SpeakerModels.load()
    try:
        synth = synth_scores(models, config)
    except ImportError as exc:
        print(f"# Synth Show not available ({exc}); skipped", file=sys.stderr)
        synth = []
    enrollment = embed_enrollment(audio.slice(*ENROLL_TURN), models, config)
    turns = segment_audio(audio.samples, enrollment, models, config)  # warm-up
    started, cpu_started = time.perf_counter(), time.process_time()
    for _ in range(REPEATS):
        turns = segment_audio(audio.samples, enrollment, models, config)
    elapsed = (time.perf_counter() - started) / REPEATS
    cpu = (time.process_time() - cpu_started) / REPEATS
    reference = read_rttm(rttm_path)
    score = score_segmentation(turns, reference, {"speaker90": "host", "speaker91": "guest"})
    crops = crop_scores(audio, reference, enrollment, models, config)
    for t in turns:
        print(f"# {t.start_s:6.2f} {t.end_s:6.2f} {t.speaker:5s} {t.confidence:.2f}")
    if synth:
        accuracy = sum(x.label_accuracy for x in synth) / len(synth)
        f1 = sum(x.boundary_f1 for x in synth) / len(synth)
        print(f"RESULT synth_label_accuracy={accuracy:.3f} fraction")
        print(f"RESULT synth_boundary_f1={f1:.3f} fraction")
    print(f"RESULT label_accuracy={score.label_accuracy:.3f} fraction")
    print(f"RESULT boundary_precision={score.boundary_precision:.3f} fraction")
    print(f"RESULT boundary_recall={score.boundary_recall:.3f} fraction")
    print(f"RESULT boundary_f1={score.boundary_f1:.3f} fraction")
    print(f"RESULT crop_label_accuracy_mean={sum(crops) / len(crops):.3f} fraction "
          f"({len(crops)} crops)")
    print(f"RESULT crop_label_accuracy_min={min(crops):.3f} fraction")
    # CPU time is what the method costs; wall time is what a user sees (noisy on a busy host).
    print(f"RESULT cpu_x_realtime={audio.duration_s / cpu:.1f} x")
    print(f"RESULT x_realtime={audio.duration_s / elapsed:.1f} x")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    raise SystemExit(main())
