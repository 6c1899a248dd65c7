"""Speaker-change segmentation on the real two-speaker sample (../shared/fixtures/audio).

Enrolls speaker90 (the host here) from one of its own turns, segments the 30 s conversation
and scores it against sample.rttm: frame label accuracy over single-speaker speech, boundary
precision/recall/F1 at ±0.5 s, and speed as multiples of real time (models loaded beforehand,
torch on one thread). Run: .venv/bin/python tests/benchmarks/bench_speakers.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

FIXTURES = Path(__file__).resolve().parents[2].parent / "shared" / "fixtures" / "audio"
ENROLL_TURN = (10.57, 14.49)  # speaker90's longest turn before speaker91 overlaps it
REPEATS = 5


def main() -> int:
    from tasks.audio import decode_audio_file
    from tasks.segment_speakers import (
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
    enrollment = embed_enrollment(audio.slice(*ENROLL_TURN), models, config)
    turns = segment_audio(audio.samples, enrollment, models, config)  # warm-up
    started = time.perf_counter()
    for _ in range(REPEATS):
        turns = segment_audio(audio.samples, enrollment, models, config)
    elapsed = (time.perf_counter() - started) / REPEATS
    score = score_segmentation(turns, read_rttm(rttm_path),
                               {"speaker90": "host", "speaker91": "guest"})
    for t in turns:
        print(f"# {t.start_s:6.2f} {t.end_s:6.2f} {t.speaker:5s} {t.confidence:.2f}")
    print(f"RESULT label_accuracy={score.label_accuracy:.3f} fraction")
    print(f"RESULT boundary_precision={score.boundary_precision:.3f} fraction")
    print(f"RESULT boundary_recall={score.boundary_recall:.3f} fraction")
    print(f"RESULT boundary_f1={score.boundary_f1:.3f} fraction")
    print(f"RESULT x_realtime={audio.duration_s / elapsed:.1f} x")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    raise SystemExit(main())
