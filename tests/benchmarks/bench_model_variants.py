"""Compare model variants (configs of the same `train` task) on one show's samples in one table.

Each variant is a `TrainConfig` of `tasks.learning.train.train`; every run is tracked in MLflow
like any other training, evaluated by `tasks.learning.evaluate.evaluate` (L, S_c, FGD,
diversity, speed) beside the baselines on the same test set, and printed as one Markdown table
plus `RESULT <kind>_<variant>_<metric>=...` lines. The paper's model is the `paper` row. On
a show that records its gestures (the Synth Show) each row also has the gesture-event recall /
precision / timing error (tasks/learning/gesture_events.py), the truth's row the detector's own.

Diagnostics (`--diagnostics`, printed, never the metric): each row's event recall / precision
again with the detector's threshold halved and with a 0.8 s window instead of 0.4 s, and the
per-rule recall: are the model's gestures missed because they are too faint (a lower threshold
finds them) or mistimed (a wider window finds them)?

Needs a data root whose samples are built (e.g. the one `make demo` wrote):

    GESTUREBOT_DATA=data .venv/bin/python tests/benchmarks/bench_model_variants.py \
        [--kind speaking] [--variants paper,attention,...] [--epochs 150] [--seeds 0,1] \
        [--diagnostics]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from storage_schemas.core.settings import Settings
from tasks.learning import gesture_events, served_model
from tasks.learning.determinism import deterministic
from tasks.learning.evaluate import (
    MEAN_POSE,
    MODEL,
    NEAREST_NEIGHBOUR,
    TRUTH,
    EvalConfig,
    evaluate,
    nearest_neighbour_baseline,
)
from tasks.learning.sample_sets import load_samples, predict_all
from tasks.learning.train import TrainConfig, model_config, train

# The demo's training (lr 0.001; the paper's 0.01 stalled at the mean pose in few epochs).
BASE = TrainConfig(learning_rate=0.001, progress=False)
VARIANTS = {
    "paper": BASE,
    "attention": dataclasses.replace(BASE, model=model_config(attention=True)),
    "scheduled_sampling": dataclasses.replace(BASE, teacher_forcing=1.0,
                                              teacher_forcing_epochs=30),
    "attention_ss": dataclasses.replace(BASE, model=model_config(attention=True),
                                        teacher_forcing=1.0, teacher_forcing_epochs=30),
    "attention_ss_dropout": dataclasses.replace(
        BASE, model=model_config(attention=True, dropout=0.2), teacher_forcing=1.0,
        teacher_forcing_epochs=30),
    "attention_ss_mirror": dataclasses.replace(BASE, model=model_config(attention=True),
                                               teacher_forcing=1.0, teacher_forcing_epochs=30,
                                               mirror_augment=True),
    "small_attention_ss": dataclasses.replace(BASE, model=model_config(hidden_size=128,
                                                                       attention=True),
                                              teacher_forcing=1.0, teacher_forcing_epochs=30),
    # word timing: each decoder step reads the words of its own and the next step
    "timing": dataclasses.replace(BASE, model=model_config(word_timing=True)),
    "timing_ss": dataclasses.replace(BASE, model=model_config(word_timing=True),
                                     teacher_forcing=1.0, teacher_forcing_epochs=30),
    "attention_timing_ss": dataclasses.replace(
        BASE, model=model_config(attention=True, word_timing=True), teacher_forcing=1.0,
        teacher_forcing_epochs=30),
    "timing_dropout": dataclasses.replace(BASE, model=model_config(word_timing=True,
                                                                   dropout=0.2)),
    "timing_lr_0.003": dataclasses.replace(BASE, learning_rate=0.003,
                                           model=model_config(word_timing=True)),
    # role input: the decoder knows whose motion it makes (host | guest)
    "role": dataclasses.replace(BASE, model=model_config(role_input=True)),
    "role_timing": dataclasses.replace(BASE, model=model_config(role_input=True,
                                                                word_timing=True)),
    "role_timing_ss": dataclasses.replace(BASE, model=model_config(role_input=True,
                                                                   word_timing=True),
                                          teacher_forcing=1.0, teacher_forcing_epochs=30),
    "role_ss": dataclasses.replace(BASE, model=model_config(role_input=True),
                                   teacher_forcing=1.0, teacher_forcing_epochs=30),
    "attention_role_ss": dataclasses.replace(BASE, model=model_config(attention=True,
                                                                      role_input=True),
                                             teacher_forcing=1.0, teacher_forcing_epochs=30),
    "role_dropout": dataclasses.replace(BASE, model=model_config(role_input=True,
                                                                 dropout=0.2)),
    "role_lr_0.003": dataclasses.replace(BASE, learning_rate=0.003,
                                         model=model_config(role_input=True)),
    "role_timing_lr_0.003": dataclasses.replace(BASE, learning_rate=0.003,
                                                model=model_config(role_input=True,
                                                                   word_timing=True)),
    "attention_role_timing_ss": dataclasses.replace(
        BASE, model=model_config(attention=True, role_input=True, word_timing=True),
        teacher_forcing=1.0, teacher_forcing_epochs=30),
    # word onsets: each decoder step reads in which of its frames words start and end
    "role_onsets": dataclasses.replace(BASE, model=model_config(role_input=True,
                                                                word_onsets=True)),
    "role_timing_onsets": dataclasses.replace(BASE, model=model_config(
        role_input=True, word_timing=True, word_onsets=True)),
    # prosody: each decoder step reads the pitch and energy of its own and the next step
    "role_prosody": dataclasses.replace(BASE, model=model_config(role_input=True,
                                                                 prosody=True)),
    "role_timing_prosody": dataclasses.replace(BASE, model=model_config(
        role_input=True, word_timing=True, prosody=True)),
    # lr 0.001 was still improving validation L at the demo's 150th epoch; 0.01 stalled
    "lr_0.003": dataclasses.replace(BASE, learning_rate=0.003),
    "attention_ss_lr_0.003": dataclasses.replace(BASE, learning_rate=0.003,
                                                 model=model_config(attention=True),
                                                 teacher_forcing=1.0, teacher_forcing_epochs=30),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--show", default="synth")
    parser.add_argument("--kind", default="speaking")
    parser.add_argument("--method", default="vector")
    parser.add_argument("--target", default="both")
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--epochs", type=int, default=150)
    parser.add_argument("--seeds", default="0",
                        help="comma-separated training seeds: each variant once per seed (the "
                             "spread says how much of a difference is the seed's)")
    parser.add_argument("--diagnostics", action="store_true",
                        help="also print each row's event recall with the detector's threshold "
                             "halved and within 0.8 s, and per rule")
    args = parser.parse_args()
    settings = Settings.from_env()
    rows = []
    diagnosed = False
    runs = [(name, int(seed)) for name in args.variants.split(",")
            for seed in args.seeds.split(",")]
    for variant, seed in runs:
        name = variant if seed == 0 else f"{variant}_seed{seed}"
        config = dataclasses.replace(VARIANTS[variant], max_epochs=args.epochs, seed=seed)
        started = time.monotonic()
        trained = train(settings, args.show, args.kind, args.method, args.target, config)
        result = evaluate(settings, trained)
        model, dist = result.scores[MODEL], result.distribution
        rows.append({"variant": name, "L": model.L, "S_c": model.S_c, "FGD": dist[MODEL].fgd,
                     "diversity": dist[MODEL].diversity,
                     "speed": dist[MODEL].motion.speed_mean,
                     "events": _events(result, MODEL),
                     "recall": _recall(result, MODEL),
                     "epochs": int(trained.metrics["epochs"]),
                     "minutes": (time.monotonic() - started) / 60})
        for key in ("L", "FGD", "diversity", "recall"):
            print(f"RESULT {args.kind}_{name}_{key}={rows[-1][key]:.4f}", flush=True)
        if args.diagnostics and result.events:
            _diagnose(settings, trained, name, args.kind, with_baselines=not diagnosed)
            diagnosed = True
    mean, nearest = result.scores[MEAN_POSE].L, result.scores[NEAREST_NEIGHBOUR].L
    print(f"RESULT {args.kind}_mean_pose_L={mean:.4f}")
    print(f"RESULT {args.kind}_nearest_neighbour_L={nearest:.4f}")
    print(f"RESULT {args.kind}_mean_pose_FGD={dist[MEAN_POSE].fgd:.4f}")
    print(f"RESULT {args.kind}_nearest_neighbour_FGD={dist[NEAREST_NEIGHBOUR].fgd:.4f}")
    for name in (MEAN_POSE, NEAREST_NEIGHBOUR, TRUTH):
        print(f"RESULT {args.kind}_{name}_event_recall={_recall(result, name):.4f}")
    best_baseline = min(mean, nearest)
    print(f"\n{args.show} {args.kind} ({args.method}, target {args.target}, "
          f"{result.test_samples} test windows); truth diversity {dist[TRUTH].diversity:.3f}, "
          f"speed {dist[TRUTH].motion.speed_mean:.3f}\n")
    print("| variant | test L | vs best baseline | S_c | FGD | diversity | speed | "
          "events R / P / timing | epochs | min |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for row in rows:
        print(f"| {row['variant']} | {row['L']:.4f} | {100 * (row['L'] / best_baseline - 1):+.1f}% "
              f"| {row['S_c']:.4f} | {row['FGD']:.3f} | {row['diversity']:.3f} | "
              f"{row['speed']:.3f} | {row['events']} | {row['epochs']} | {row['minutes']:.1f} |")
    print(f"| mean pose | {mean:.4f} | | | {dist[MEAN_POSE].fgd:.3f} | "
          f"{dist[MEAN_POSE].diversity:.3f} | 0 | {_events(result, MEAN_POSE)} | | |")
    print(f"| nearest neighbour | {nearest:.4f} | | | {dist[NEAREST_NEIGHBOUR].fgd:.3f} | "
          f"{dist[NEAREST_NEIGHBOUR].diversity:.3f} | "
          f"{dist[NEAREST_NEIGHBOUR].motion.speed_mean:.3f} | "
          f"{_events(result, NEAREST_NEIGHBOUR)} | | |")
    print(f"| ground truth (detector ceiling) | 0 | | 1 | 0 | {dist[TRUTH].diversity:.3f} | "
          f"{dist[TRUTH].motion.speed_mean:.3f} | {_events(result, TRUTH)} | | |")


def _diagnose(settings: Settings, trained, name: str, kind: str, with_baselines: bool) -> None:
    """Print the event recall / precision of the model (and, once, of the nearest neighbour and
    the truth) as scored, with the threshold halved, within 0.8 s, and both; and per rule."""
    splits = load_samples(settings, trained.show, trained.kind, trained.method,
                          trained.learning_target, version=trained.lineage.samples_version,
                          prosody=trained.config.model.prosody)
    version = trained.lineage.samples_version
    events = {split: gesture_events.window_events(settings, trained.show, trained.kind,
                                                  trained.method, version, samples)
              for split, samples in splits.items()}
    config = EvalConfig().events
    detector = gesture_events.load_or_fit_detector(settings, splits["train"], events["train"],
                                                   splits["val"], events["val"], config)
    test = splits["test"]
    with deterministic(trained.config.num_threads):
        predictions = {name: predict_all(served_model.load_network(trained.model_uri), test)}
        if with_baselines:
            predictions[NEAREST_NEIGHBOUR] = nearest_neighbour_baseline(splits["train"], test)
            predictions[TRUTH] = test.target_steps
    wide = dataclasses.replace(config, tolerance_s=0.8)
    low = detector.threshold / 2
    for who, steps in predictions.items():
        cells = []
        for key, label, cfg, threshold in (
                ("scored", "as scored", config, None),
                ("half_threshold", f"threshold {low:.3f}", config, low),
                ("wide", "within 0.8 s", wide, None),
                ("wide_half_threshold", "both", wide, low)):
            o = gesture_events.event_scores(detector, steps, test, events["test"], cfg,
                                            threshold).overall
            cells.append(f"{label} {o.recall:.3f} / {o.precision:.3f}")
            print(f"RESULT {kind}_{who}_diag_recall_{key}={o.recall:.4f}")
        per_rule = gesture_events.event_scores(detector, steps, test, events["test"],
                                               config).rules
        rules = ", ".join(f"{rule} {r.recall:.2f} ({r.true})" for rule, r in per_rule.items()
                          if rule != gesture_events.ALL_RULES)
        print(f"DIAG {who} (threshold {detector.threshold:.2f}): recall / precision "
              f"{'; '.join(cells)}. Per rule (true events): {rules}", flush=True)


def _recall(result, name: str) -> float:
    """Gesture-event recall within 0.4 s (NaN on a show without recorded events)."""
    return result.events[name].overall.recall if name in result.events else float("nan")


def _events(result, name: str) -> str:
    if name not in result.events:
        return "n/a"
    o = result.events[name].overall
    return f"{o.recall:.3f} / {o.precision:.3f} / {o.timing_s:.3f} s"


if __name__ == "__main__":
    main()
