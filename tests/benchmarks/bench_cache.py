"""What the cache contract costs per task run: the code hash of a stage's import closure, a
whole key (config + table fingerprints + code), and the output check of a record.

    .venv/bin/python tests/benchmarks/bench_cache.py [--videos 50] [--repeat 20]

Prints `RESULT` lines (milliseconds per call, best of --repeat). The first code hash of a
process also walks the imports and maps packages to distributions (`first_code_hash_ms`);
later ones only hash the sources.
"""

from __future__ import annotations

import argparse
import tempfile
import time

from storage_schemas import get_table, io
from storage_schemas.core.settings import Settings
from tasks.core import caching
from tests.storage_schemas.factories import valid_rows

STAGES = ("tasks.audio.decode", "tasks.audio.speakers", "tasks.audio.transcripts",
          "tasks.pose.stage", "tasks.gesture.normalize", "tasks.learning.word_vectors",
          "tasks.learning.samples", "tasks.learning.train")


def best_ms(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        started = time.perf_counter()
        fn()
        times.append(time.perf_counter() - started)
    return 1000 * min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--videos", type=int, default=50)
    parser.add_argument("--repeat", type=int, default=20)
    args = parser.parse_args()

    started = time.perf_counter()
    caching.code_fingerprint(STAGES[0])
    print(f"RESULT first_code_hash_ms={1000 * (time.perf_counter() - started):.1f} ms")
    for stage in STAGES:
        closure = caching.import_closure(stage)
        ms = best_ms(lambda s=stage: caching.code_fingerprint(s), args.repeat)
        print(f"RESULT code_hash_ms[{stage}]={ms:.2f} ms ({len(closure.modules)} modules)")

    with tempfile.TemporaryDirectory() as root:
        settings = Settings(data_root=f"{root}/data")
        clips = get_table("clips")
        written = []
        for i in range(args.videos):
            video = f"vid-{i:03d}"
            rows = [{**r, "video_id": video, "clip_id": f"{video}-{r['clip_id']}"}
                    for r in valid_rows(clips, 5)]
            written.append(io.write_partition(clips, rows, settings, show="synth",
                                              video_id=video))
        policy = caching.stage_cache_policy(tables={"clips": ("show",)})
        inputs = {"show": "synth", "settings": settings, "config": {"a": 1}}
        ms = best_ms(lambda: caching._digest(policy.key_payload("tasks.learning.samples",
                                                                inputs)), args.repeat)
        print(f"RESULT key_ms[show-level, clips of {args.videos} videos]={ms:.2f} ms")
        ms = best_ms(lambda: caching.stale_reason(written, settings), max(3, args.repeat // 4))
        print(f"RESULT output_check_ms[{args.videos} partitions]={ms:.2f} ms "
              f"({ms / args.videos:.3f} ms per partition)")


if __name__ == "__main__":
    main()
