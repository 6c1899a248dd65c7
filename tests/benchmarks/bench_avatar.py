"""Avatar rendering speed on a Synth Show episode's ground truth (host | guest side by side).

Prints `RESULT avatar_draw_2panel_fps`, `avatar_mp4_fps` (drawing + H.264 encoding),
`avatar_gif_fps`, and `avatar_fps` (drawing one 360x400 panel) last. Best of `--repeats`
runs: the machine is shared, so the best run is the least disturbed one. Usage:

    .venv/bin/python tests/benchmarks/bench_avatar.py [--seconds 20] [--repeats 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from tasks.gesture.normalize import normalize_vector, rotate, vectors_to_coordinates
from tasks.motion.avatar import Panel, RenderConfig, Word, render_frames, render_video
from tasks.sources.synth_show import SynthShowConfig, generate_truth


def episode_panels(seconds: float) -> tuple[list[Panel], list[Word]]:
    truth = generate_truth(SynthShowConfig(n_episodes=1, min_duration_s=seconds,
                                           max_duration_s=seconds), 0)
    panels = []
    for r, role in enumerate(("host", "guest")):
        vectors, _ = normalize_vector(rotate(truth.keypoints_3d[:, r].astype(np.float64))[0])
        panels.append(Panel(role, vectors_to_coordinates(vectors)))
    words = [Word(w.text, w.start_s, w.end_s) for w in truth.words]
    return panels, words


def best_fps(run, n_frames: int, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - start)
    return n_frames / best


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    panels, words = episode_panels(args.seconds)
    n = panels[0].keypoints.shape[0]
    config = RenderConfig()
    print(f"# {n} frames, {config.camera.width}x{config.camera.height} per panel", flush=True)
    two = best_fps(lambda: sum(1 for _ in render_frames(panels, config, words)), n, args.repeats)
    print(f"RESULT avatar_draw_2panel_fps={two:.0f} frames/s", flush=True)
    with tempfile.TemporaryDirectory() as folder:
        mp4 = best_fps(lambda: render_video(panels, Path(folder) / "a.mp4", config, words), n,
                       args.repeats)
        print(f"RESULT avatar_mp4_fps={mp4:.0f} frames/s", flush=True)
        short = [Panel(p.title, p.keypoints[:100]) for p in panels]
        gif = best_fps(lambda: render_video(short, Path(folder) / "a.gif", config, words), 100,
                       args.repeats)
        print(f"RESULT avatar_gif_fps={gif:.0f} frames/s", flush=True)
    one = best_fps(lambda: sum(1 for _ in render_frames(panels[:1], config)), n, args.repeats)
    print(f"RESULT avatar_fps={one:.0f} frames/s", flush=True)


if __name__ == "__main__":
    main()
