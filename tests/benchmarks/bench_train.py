"""Training throughput and generation latency of the paper-size models (hidden 360, CPU).

Prints `RESULT train_samples_per_s_<kind>=...` for both models (the real `fit` loop: Adam,
batch 64, eq. (3) loss, gradient clipping; best epoch of `--epochs`, validation excluded),
`RESULT train_samples_per_s=...` (listening, the larger model), `RESULT generate_ms_<kind>=...`
and last `RESULT generate_ms=...`: the median latency of one 7-step generation of the
listening model for one window (batch 1), the robot's real-time path (target < 5 ms).
The same two numbers for the speaking variant with attention over the words and scheduled
sampling (`..._speaking_attention`): the paper's model is "before", the variant "after".
The machine may be shared: say so when you quote the numbers. Usage:

    .venv/bin/python tests/benchmarks/bench_train.py [--samples 640] [--epochs 3] [--threads 1]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import torch

from tasks.learning.sample_sets import SampleSet
from tasks.learning.train import TrainConfig, fit, model_config, seeded_model


def random_samples(count: int, seed: int = 0) -> SampleSet:
    g = torch.Generator().manual_seed(seed)
    lengths = torch.randint(1, 8, (count,), generator=g)
    mask = torch.arange(7).unsqueeze(0) < lengths.unsqueeze(1)  # (N, 7)
    words = torch.randn(count, 7, 360, generator=g) * mask.unsqueeze(-1)
    steps = torch.rand(count, 7, 360, generator=g) * mask.unsqueeze(-1)
    targets = torch.rand(count, 7, 360, generator=g) * mask.unsqueeze(-1)
    return SampleSet(tuple(f"s{i:05d}" for i in range(count)), words, mask, steps, mask,
                     targets)


def generation_ms(model, samples: SampleSet, repeats: int) -> float:
    one = samples.take(torch.tensor([0]))
    args = (one.word_vectors, one.word_mask) if model.KIND == "speaking" else \
        (one.word_vectors, one.word_mask, one.input_steps, one.step_mask)
    for _ in range(20):
        model.generate(*args)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        model.generate(*args)
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=640)
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=300)
    args = parser.parse_args()
    config = TrainConfig(model=model_config(), max_epochs=args.epochs, patience=args.epochs,
                         num_threads=args.threads, progress=False)
    samples = random_samples(args.samples)
    results = {}
    for kind in ("speaking", "listening"):
        model = seeded_model(kind, config)
        history = fit(model, samples, None, config).history
        results[f"train_samples_per_s_{kind}"] = max(r.samples_per_s for r in history)
        torch.set_num_threads(args.threads)
        results[f"generate_ms_{kind}"] = generation_ms(model, samples, args.repeats)
    variant = dataclasses.replace(config, model=model_config(attention=True),
                                  teacher_forcing=1.0, teacher_forcing_epochs=30)
    model = seeded_model("speaking", variant)
    history = fit(model, samples, None, variant).history
    results["train_samples_per_s_speaking_attention"] = max(r.samples_per_s for r in history)
    torch.set_num_threads(args.threads)
    results["generate_ms_speaking_attention"] = generation_ms(model, samples, args.repeats)
    params = sum(p.numel() for p in seeded_model("listening", config).parameters())
    print(f"# paper-size models: hidden {config.model.hidden_size}, listening "
          f"{params / 1e6:.2f} M parameters, {args.threads} thread(s), "
          f"torch {torch.__version__}")
    for kind in ("speaking", "listening"):
        print(f"RESULT train_samples_per_s_{kind}={results[f'train_samples_per_s_{kind}']:.0f}"
              " samples/s")
    print("RESULT train_samples_per_s_speaking_attention="
          f"{results['train_samples_per_s_speaking_attention']:.0f} samples/s")
    print(f"RESULT train_samples_per_s={results['train_samples_per_s_listening']:.0f} samples/s")
    for kind in ("speaking", "listening"):
        print(f"RESULT generate_ms_{kind}={results[f'generate_ms_{kind}']:.2f} ms")
    print("RESULT generate_ms_speaking_attention="
          f"{results['generate_ms_speaking_attention']:.2f} ms")
    print(f"RESULT generate_ms={results['generate_ms_listening']:.2f} ms")


if __name__ == "__main__":
    main()
