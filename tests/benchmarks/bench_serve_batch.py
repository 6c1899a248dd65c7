"""One batched step call of the live service's step engine against one call per step.

`MotionGenerator.last_steps` makes step n of many sessions' windows in one network call
(tasks/serve/engine.py batches every session's due steps per tick). Paper-size networks with
random weights (the compute is measured), requests with 1-7 steps and, for listening, a random
speaker and 0-n words. Prints `RESULT <kind>_b<B>_batch_ms=` (one call for B steps),
`_per_step_ms=` and `_one_by_one_ms=` (B calls of `first_steps`). Torch on 1 thread; the
machine may be shared: say its load beside the numbers. Usage:

    .venv/bin/python tests/benchmarks/bench_serve_batch.py [--sizes 1 4 12 25 50]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

WORDS = ("so", "tell", "me", "about", "the", "big", "show")


def requests(size: int, kind: str, rng: np.random.Generator) -> list:
    from tasks.learning.served_model import StepRequest

    out = []
    for _ in range(size):
        n = int(rng.integers(1, 8))
        if kind == "speaking":
            out.append(StepRequest(WORDS[:n], n))
        else:
            k = int(rng.integers(0, n + 1))
            out.append(StepRequest(WORDS[:k], n, rng.normal(size=(7, 360)).astype(np.float32),
                                   np.arange(7) < n))
    return out


def timed(call, repeats: int) -> float:  # noqa: ANN001
    call()
    started = time.perf_counter()
    for _ in range(repeats):
        call()
    return (time.perf_counter() - started) / repeats * 1e3


def main() -> None:
    import torch
    from bench_serve import paper_models

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 4, 12, 25, 50])
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(1)
    models = paper_models()
    rng = np.random.default_rng(0)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    for kind in ("speaking", "listening"):
        generator = getattr(models, kind)
        for size in args.sizes:
            batch = requests(size, kind, rng)
            ms = timed(lambda g=generator, b=batch: g.last_steps(b), args.repeats)
            alone = timed(lambda g=generator, b=batch: [
                g.first_steps(r.words, r.n_steps, r.speaker_steps, r.step_mask) for r in b],
                max(1, args.repeats // 4))
            print(f"RESULT {kind}_b{size}_batch_ms={ms:.2f}")
            print(f"RESULT {kind}_b{size}_per_step_ms={ms / size:.2f}")
            print(f"RESULT {kind}_b{size}_one_by_one_ms={alone:.2f}")
    print(f"RESULT load_average_1min={os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
