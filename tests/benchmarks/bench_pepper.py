"""Pepper retargeting: speed, reach, and the error the key-frame rate causes (paper: 1 in 10).

On a Synth Show episode's ground truth (host and guest, vector-normalised) and on a 2 Hz wave,
prints per key rate k in (10, 5, 3) the arm direction error of key frames + interpolation
against retargeting every frame (`vs_full`: the aliasing alone) and against the requested
directions (`vs_request`: what a viewer sees, clamping included), then
`RESULT pepper_key10_error_deg` (mean, episode, linear) last. Usage:

    .venv/bin/python tests/benchmarks/bench_pepper.py [--seconds 60]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from storage_schemas.core.skeleton import SKELETON
from tasks.gesture.normalize import normalize_vector, rotate
from tasks.pepper import INTERPOLATIONS, key_rate_error, retarget
from tasks.sources.synth_show import SynthShowConfig, generate_truth


def episode_vectors(seconds: float) -> np.ndarray:
    truth = generate_truth(SynthShowConfig(n_episodes=1, min_duration_s=seconds,
                                           max_duration_s=seconds), 0)
    people = [normalize_vector(rotate(truth.keypoints_3d[:, r].astype(np.float64))[0])[0]
              for r in range(2)]
    return np.concatenate(people)


def wave(seconds: float, hz: float = 2.0) -> np.ndarray:
    """Upper arm out to the side, forearm swinging +-45 deg at `hz`."""
    t = np.arange(int(seconds * 25)) / 25.0
    v = np.zeros((len(t), len(SKELETON), 3))
    v[:, 1:] = [0.0, 0.0, 1.0]
    for name in ("right_elbow", "right_wrist", "left_hip", "right_hip"):
        v[:, SKELETON.index(name)] = [0.0, 0.0, -1.0]
    v[:, SKELETON.index("left_shoulder")] = [1.0, 0.0, 0.0]
    v[:, SKELETON.index("right_shoulder")] = [-1.0, 0.0, 0.0]
    v[:, SKELETON.index("left_elbow")] = [0.96, -0.28, 0.0]
    swing = np.pi / 4 * np.sin(2 * np.pi * hz * t)
    v[:, SKELETON.index("left_wrist")] = np.stack(
        [np.sin(swing), -0.3 * np.ones_like(t), np.cos(swing)], axis=1)
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=60.0)
    args = parser.parse_args()
    headline = None
    for name, vectors in (("wave2hz", wave(10.0)), ("episode", episode_vectors(args.seconds))):
        start = time.perf_counter()
        result = retarget(vectors)
        seconds = time.perf_counter() - start
        print(f"# {name}: {len(vectors)} frames", flush=True)
        print(f"RESULT pepper_{name}_retarget_fps={len(vectors) / seconds:.0f} frames/s")
        summary = result.summary()
        print(f"RESULT pepper_{name}_clamped_fraction={summary['clamped_frame_fraction']:.3f} "
              "frames")
        for chain in ("left_upper_arm", "left_forearm", "head"):
            print(f"RESULT pepper_{name}_{chain}_deviation={summary[chain + '_mean_deg']:.3f} "
                  f"deg (max {summary[chain + '_max_deg']:.1f})")
        for interpolation in INTERPOLATIONS:
            for k in (10, 5, 3):
                e = key_rate_error(result, k, interpolation=interpolation)
                print(f"RESULT pepper_{name}_{interpolation}_key{k}_vs_full="
                      f"{e.mean_vs_full_rate:.2f} deg (p95 {e.p95_vs_full_rate:.1f}, "
                      f"max {e.max_vs_full_rate:.1f}; vs request mean {e.mean_vs_request:.2f})")
                if name == "episode" and interpolation == "linear" and k == 10:
                    headline = e.mean_vs_full_rate
    print(f"RESULT pepper_key10_error_deg={headline:.2f} deg")


if __name__ == "__main__":
    main()
