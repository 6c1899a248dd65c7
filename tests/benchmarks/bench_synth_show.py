"""Benchmark the Synth Show generator: fast ground-truth mode and the full rendered episode.

    .venv/bin/python tests/benchmarks/bench_synth_show.py [--duration 60] [--workers 2]

Prints `RESULT <name>=<value> <unit>`; the headline, last, is render_fps: frames per second of
the whole generator for one rendered episode (speech + grammar + render + H.264/AAC mux +
captions + truth files), wall clock, on `--workers` render processes. Numbers taken on a shared
machine are noisy: run it when the machine is otherwise idle.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from tasks.sources.synth_show import SynthShowConfig, generate_episode, generate_truths


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="episode length (s)")
    parser.add_argument("--workers", type=int, default=2, help="render processes")
    parser.add_argument("--truth-episodes", type=int, default=6,
                        help="episodes (20-120 s) for the fast ground-truth mode")
    args = parser.parse_args()

    fast = SynthShowConfig(show="bench-fast", n_episodes=args.truth_episodes, seed=11)
    started = time.perf_counter()
    seconds = sum(t.duration_s for t in generate_truths(fast, workers=args.workers))
    elapsed = time.perf_counter() - started
    print(f"RESULT truth_episodes_per_min={60 * args.truth_episodes / elapsed:.1f} episodes/min")
    print(f"RESULT truth_speedup={seconds / elapsed:.1f} x real time")

    config = SynthShowConfig(show="bench", n_episodes=1, seed=12,
                             min_duration_s=args.duration, max_duration_s=args.duration)
    with tempfile.TemporaryDirectory() as out:
        started = time.perf_counter()
        episode = generate_episode(config, 0, Path(out), workers=args.workers)
        elapsed = time.perf_counter() - started
        frames = round(args.duration * config.fps)
        print(f"RESULT episode_wall_s={elapsed:.1f} s ({args.duration:.0f} s episode, "
              f"{episode.video.stat().st_size / 1e6:.1f} MB mp4)")
        print(f"RESULT render_fps={frames / elapsed:.1f} frames/s")


if __name__ == "__main__":
    main()
