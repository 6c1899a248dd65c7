"""Benchmark: the whole pose stage (decode + inference + tracking + filters + write) in frames/s.

Two-person input: a Synth Show episode (the real generator, cached under the model cache so it
is rendered once per machine, never committed) at 1280x720 and at 640x360, its speaker turns as
clips. With --baseline it also times the plain PoseLandmarker loop (12.8 fps at 640x360,
8.6 fps at 1280x720 on 2 cores when first measured) on the same file, so the two compare under the
same
load. CPU time per frame (the stage's process and its workers) is printed too: it hardly
depends on how busy the machine is, wall-clock frames/s does (2 cores shared with others).

    .venv/bin/python tests/benchmarks/bench_pose.py [--seconds 40] [--workers 2] [--repeat 3]
        [--baseline]

Prints `RESULT fps_1280x720=<v> fps` and, last (the headline), `RESULT fps_640x360=<v> fps`:
the best of --repeat runs (the first run of a process also starts the worker server, ~1-2 s).

With --before-after, at 640x360 it also runs the stage with camera-cut detection, shot layouts,
the plausibility check and the people count off (`fps_640x360_before`) interleaved with the
default stage without the people count (`fps_640x360_after_no_count`) and the whole default
stage (`fps_640x360_after`), and scores the implausible flag against the generator's truth: of the
frames whose 2D elbow or wrist error exceeds 0.3 shoulder widths, the share flagged
(`implausible_recall`), and of the other frames, the share flagged (`implausible_false_rate`).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tasks.pose.bundle import cache_dir, ensure_pose_bundle  # noqa: E402
from tasks.pose.stage import PoseStageConfig  # noqa: E402
from tests.tasks.pose.media import estimate_episode  # noqa: E402

RESOLUTIONS = ((1280, 720, 1200.0), (640, 360, 600.0))  # width, height, focal length (px)


def episode(width: int, height: int, focal: float, seconds: float):
    from tasks.sources.synth_show import SynthShowConfig, generate_episode

    config = SynthShowConfig(show="bench", n_episodes=1, min_duration_s=seconds,
                             max_duration_s=seconds, width=width, height=height,
                             focal_px=focal)
    return generate_episode(config, 0, cache_dir() / "bench-media" / f"{width}x{height}",
                            workers=2)


def baseline_fps(media: Path, limit: int) -> float:
    """The plain loop: decode every frame, PoseLandmarker VIDEO mode, one process."""
    import av
    import mediapipe as mp
    from mediapipe.tasks.python import BaseOptions, vision

    options = vision.PoseLandmarkerOptions(
        base_options=BaseOptions(model_asset_path=str(ensure_pose_bundle())),
        running_mode=vision.RunningMode.VIDEO, num_poses=2)
    started = time.perf_counter()
    n = 0
    with vision.PoseLandmarker.create_from_options(options) as landmarker, \
            av.open(str(media)) as container:
        for frame in container.decode(video=0):
            rgb = frame.to_ndarray(format="rgb24")
            landmarker.detect_for_video(mp.Image(image_format=mp.ImageFormat.SRGB, data=rgb),
                                        round(frame.time * 1000))
            n += 1
            if n >= limit:
                break
    return n / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=40.0, help="episode length")
    parser.add_argument("--workers", type=int, default=PoseStageConfig().workers)
    parser.add_argument("--baseline", action="store_true", help="also time the plain loop")
    parser.add_argument("--repeat", type=int, default=3, help="runs per resolution (best kept)")
    parser.add_argument("--before-after", action="store_true",
                        help="640x360 only: cut detection + plausibility off vs on, and the "
                             "implausible flag scored against the truth")
    args = parser.parse_args()
    if args.before_after:
        before_after(args)
        return

    from tasks.sources.synth_show import read_truth

    ensure_pose_bundle()
    config = PoseStageConfig(workers=args.workers)
    print(f"# {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at start; "
          f"workers={config.workers}")
    results = {}
    for width, height, focal in RESOLUTIONS:
        files = episode(width, height, focal, args.seconds)
        truth = read_truth(files.folder)
        name = f"{width}x{height}"
        runs, baselines = [], []
        # Repeats interleaved with the baseline, best of each reported: the 2 cores are shared,
        # so a single run mostly measures the neighbours' load.
        for _ in range(args.repeat):
            result, _ = estimate_episode(files, truth, config)
            runs.append(result)
            print(f"# {name}: {result.frames_decoded} frames in {result.seconds:.1f} s "
                  f"({result.frames_decoded / result.seconds:.1f} fps, "
                  f"{1000 * result.cpu_s / result.frames_decoded:.1f} ms CPU/frame), "
                  f"{result.clips_kept}/{result.clips_judged} clips kept, "
                  f"{result.frames_written} two-person frames, load average "
                  f"{os.getloadavg()[0]:.1f}", flush=True)
            if args.baseline:
                baselines.append(baseline_fps(files.video, result.frames_decoded))
                print(f"# {name} baseline: {baselines[-1]:.1f} fps", flush=True)
        best = min(runs, key=lambda r: r.seconds)
        print(f"RESULT cpu_ms_per_frame_{name}="
              f"{1000 * min(r.cpu_s / r.frames_decoded for r in runs):.1f} ms")
        if args.baseline:
            print(f"RESULT baseline_fps_{name}={max(baselines):.1f} fps")
        results[name] = best.frames_decoded / best.seconds
    print(f"RESULT fps_1280x720={results['1280x720']:.1f} fps")
    print(f"RESULT fps_640x360={results['640x360']:.1f} fps")


def flag_scores(poses, truth, bad_at: float = 0.3, pixels: bool = False
                ) -> tuple[float, float, int, int]:
    """(recall on bad frames, false-flag rate on good frames, n bad, n good) of `implausible`.

    A frame-person is bad when its 2D elbow or wrist lies more than `bad_at` (0.3) shoulder
    widths from the truth (after removing each joint's constant offset: MediaPipe marks joints
    a few pixels above the centres the truth uses).

    pixels=False (the scoring every number before 2026-12-22 used): distances in normalised
    image coordinates (x / width, y / height), so on a 16:9 frame a vertical error counts 16/9
    times a horizontal one of the same pixels against a (mostly horizontal) shoulder width.
    pixels=True measures the error and the shoulder width in pixels.
    """
    import numpy as np
    import polars as pl

    from storage_schemas.core.skeleton import SKELETON

    joints = [SKELETON.index(f"{s}_{j}") for s in ("left", "right") for j in ("elbow", "wrist")]
    ls, rs = SKELETON.index("left_shoulder"), SKELETON.index("right_shoulder")
    bad_all, flag_all = [], []
    for index, role in enumerate(("host", "guest")):
        rows = poses.filter(pl.col("role") == role).sort("frame")
        if rows.height == 0:
            continue
        ours = np.stack(rows["keypoints_2d"].to_numpy()).reshape(-1, 12, 2)
        gt = truth.arrays["keypoints_2d"][rows["frame"].to_numpy(), index]
        if pixels:
            camera = truth.document["scene"]["camera"]
            scale = np.array([1.0, float(camera["height"]) / camera["width"]])
            ours, gt = ours * scale, gt * scale
        width = np.linalg.norm(gt[:, ls] - gt[:, rs], axis=-1)[:, None]
        diff = ours[:, joints] - gt[:, joints]
        diff = diff - np.median(diff, axis=0)  # the constant marking offset
        error = np.linalg.norm(diff, axis=-1) / np.maximum(width, 1e-6)
        bad_all.append((error > bad_at).any(axis=1))
        flag_all.append(rows["implausible"].to_numpy().astype(bool))
    bad, flag = np.concatenate(bad_all), np.concatenate(flag_all)
    recall = float(flag[bad].mean()) if bad.any() else float("nan")
    false_rate = float(flag[~bad].mean()) if (~bad).any() else float("nan")
    return recall, false_rate, int(bad.sum()), int((~bad).sum())


def before_after(args: argparse.Namespace) -> None:
    from dataclasses import replace

    from tasks.pose.crowd import CrowdConfig
    from tasks.pose.layout import LayoutConfig
    from tasks.pose.plausibility import PlausibilityConfig
    from tasks.pose.shots import ShotConfig
    from tasks.sources.synth_show import read_truth

    ensure_pose_bundle()
    after = PoseStageConfig(workers=args.workers)
    before = replace(after, shots=ShotConfig(detect_cuts=False),
                     plausibility=PlausibilityConfig(enabled=False),
                     layout=LayoutConfig(detect=False), crowd=CrowdConfig(enabled=False))
    no_count = replace(after, crowd=CrowdConfig(enabled=False))
    print(f"# {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at start; "
          f"workers={after.workers}")
    files = episode(640, 360, 600.0, args.seconds)
    truth = read_truth(files.folder)
    fps: dict[str, list[float]] = {"before": [], "after_no_count": [], "after": []}
    scores = scores_px = None
    for _ in range(args.repeat):
        for name, config in (("before", before), ("after_no_count", no_count),
                             ("after", after)):
            result, read = estimate_episode(files, truth, config, ("poses",))
            if name == "after" and scores is None:
                scores = flag_scores(read["poses"], truth)
                scores_px = flag_scores(read["poses"], truth, pixels=True)
            fps[name].append(result.frames_decoded / result.seconds)
            print(f"# 640x360 {name}: {result.frames_decoded / result.seconds:.1f} fps, "
                  f"{1000 * result.cpu_s / result.frames_decoded:.1f} ms CPU/frame, "
                  f"{result.clips_kept}/{result.clips_judged} clips kept, load average "
                  f"{os.getloadavg()[0]:.1f}", flush=True)
    assert scores is not None and scores_px is not None
    recall, false_rate, n_bad, n_good = scores
    print(f"# implausible flag: {n_bad} bad frame-persons, {n_good} good")
    print(f"RESULT implausible_recall={recall:.3f}")
    print(f"RESULT implausible_false_rate={false_rate:.4f}")
    print(f"# scored in pixels: {scores_px[2]} bad, {scores_px[3]} good")
    print(f"RESULT implausible_recall_px={scores_px[0]:.3f}")
    print(f"RESULT implausible_false_rate_px={scores_px[1]:.4f}")
    for name, values in fps.items():
        print(f"RESULT fps_640x360_{name}={max(values):.1f} fps")


if __name__ == "__main__":
    main()
