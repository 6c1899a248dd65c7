"""Throughput of rotation + each normalisation over 1M frames (float32, as stored).

Prints `RESULT <method>_frames_per_s=<value> frames/s` per method (rotation included, as the
stage runs it), `vector_frames_per_s` last. Best of `--repeats` runs: the machine is shared, so
the best run is the least disturbed one. Usage:

    .venv/bin/python tests/benchmarks/bench_normalize.py [--frames 1000000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from storage_schemas.core.skeleton import N_KEYPOINTS
from tasks.gesture.normalize import compute_global_stats, normalize_frames, rotate


def realistic_poses(n_frames: int, seed: int = 0) -> np.ndarray:
    """(n, 12, 3) float32 poses: a random skeleton placed and turned at random per frame."""
    rng = np.random.default_rng(seed)
    base = rng.normal(scale=0.3, size=(N_KEYPOINTS, 3))
    jitter = rng.normal(scale=0.05, size=(n_frames, N_KEYPOINTS, 3))
    angle = rng.uniform(-np.pi, np.pi, size=n_frames)
    c, s = np.cos(angle), np.sin(angle)
    K = base + jitter
    x, y = K[..., 0].copy(), K[..., 1].copy()
    K[..., 0] = c[:, None] * x - s[:, None] * y
    K[..., 1] = s[:, None] * x + c[:, None] * y
    K += rng.normal(scale=1.0, size=(n_frames, 1, 3))
    return K.astype(np.float32)


def best_time(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    K = realistic_poses(args.frames)
    stats = compute_global_stats(rotate(K)[0])
    seconds = best_time(lambda: rotate(K), args.repeats)
    print(f"RESULT rotation_frames_per_s={args.frames / seconds:.0f} frames/s")
    for method in ("individual", "global", "vector"):
        seconds = best_time(lambda m=method: normalize_frames(K, m, stats), args.repeats)
        print(f"RESULT {method}_frames_per_s={args.frames / seconds:.0f} frames/s")


if __name__ == "__main__":
    main()
