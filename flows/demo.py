"""`make demo`: the whole system on a generated Synth Show, end to end, on this machine.

1. A small Synth Show manifest is written under the data root (a few rendered episodes).
2. `write_synth_ground_truth`: more episodes in the fast ground-truth mode (clips, words and
   poses straight from the generator, no rendering) for training volume.
3. `retrain`: `build-dataset` through the real pipeline on the rendered episodes (render ->
   download -> audio -> speakers -> captions -> MediaPipe poses -> normalisation -> word
   vectors -> samples), then train, evaluate and promote the champion models.
4. `synthesize`: a sentence through the champion speaking model -> avatar video + Pepper
   timeline.
5. A summary: tables and row counts, where the video is, how to open the MLflow UI.

Everything is cached: a rerun regenerates nothing and trains nothing unless a setting changed.
Small defaults keep it to minutes on 2 cores (measured: README, "Demo"); bigger runs through
the environment: GESTUREBOT_DEMO_EPISODES (rendered, default 2), GESTUREBOT_DEMO_EPISODE_S (20),
GESTUREBOT_DEMO_FAST_EPISODES (60), GESTUREBOT_DEMO_EPOCHS (150), GESTUREBOT_DEMO_TEXT,
GESTUREBOT_DEMO_BROADCAST (rendered episodes per broadcast condition, default 1; 0: none),
GESTUREBOT_DATA (data root, default ./data), GESTUREBOT_TASK_RUNNER=dask.

Besides the plain two-shot episodes, the rendered part films one episode of each broadcast
condition the stages must cope with (paper IV-A/IV-B: clips are cut at changes of speaker and
kept only with exactly two people): broadcast sound with camera cuts, a split-screen remote
interview, a walk-on third person. The summary shows, per condition, what the speaker and pose
stages kept and dropped, and why.
"""

from __future__ import annotations

import logging
import math
import os
import re
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from storage_schemas.core.settings import apply_offline_env, env

# Before Prefect or MLflow is imported: no telemetry, no analytics (docs/design.md).
apply_offline_env()

from prefect import flow  # noqa: E402

from flows import console  # noqa: E402
from flows.reporting import ClipVerdicts, clip_verdicts, table_counts  # noqa: E402
from flows.retrain import retrain  # noqa: E402
from flows.runtime import RunnerConfig, resolve_settings, run_flow  # noqa: E402
from flows.supervision import INTERRUPTED_EXIT, Interrupted, interruptible  # noqa: E402
from flows.synthesize import DEFAULT_TEXT, synthesize  # noqa: E402
from storage_schemas.core.errors import ConfigError  # noqa: E402
from storage_schemas.core.settings import Settings  # noqa: E402
from storage_schemas.layout import synth_dir  # noqa: E402
from tasks.core import mlflow_store  # noqa: E402
from tasks.learning.evaluate import (  # noqa: E402
    MEAN_POSE,
    MIMICRY,
    NEAREST_NEIGHBOUR,
    PREDICTOR_LABELS,
    TRUTH,
)
from tasks.learning.registry import PromotionResult  # noqa: E402
from tasks.motion.synthesize import SynthesisResult  # noqa: E402
from tasks.report.dataset import ReportResult, dataset_report  # noqa: E402
from tasks.sources.build_config import RECOMMENDED_LEARNING_RATE  # noqa: E402
from tasks.sources.manifest import synth_manifest_text  # noqa: E402
from tasks.sources.synth_show import SynthShowConfig  # noqa: E402
from tasks.sources.synth_show.stage import write_synth_ground_truth  # noqa: E402

log = logging.getLogger(__name__)
SHOW = "synth"
# The fast-mode episodes draw from another seed, so their video ids never collide with the
# rendered ones (ids are <show>-<seed>-e<index>). Splits are drawn by hashing video ids, so a
# small show can miss a split by chance: with this seed the default 60 + 2 episodes give
# 46 train / 7 val / 9 test videos (seed 1000 gave no test video among 26 at all).
FAST_SEED_OFFSET = 2
# The rendered episodes' conditions: each is its own `[[sources]]` synth entry with its own seed
# (seed + offset), so its video ids never collide with the plain or fast-mode episodes'.
PLAIN = "plain two-shot"


@dataclass(frozen=True)
class DemoCondition:
    """One broadcast condition of the demo's rendered part: SynthShowConfig options."""

    name: str
    seed_offset: int
    options: tuple[tuple[str, object], ...]


BROADCAST_CONDITIONS: tuple[DemoCondition, ...] = (
    # A studio show's sound (the audience murmur and the band's bed under the speech, laughter,
    # applause and stings after turns, speakers starting before the other stops) and its camera
    # cutting between the two-shot and close-ups: the speaker stage drops the sounds and the
    # overlaps, the pose stage leaves the close-ups out.
    DemoCondition("broadcast sound + camera cuts", 10, (
        ("audience_snr_db", 20.0), ("music_snr_db", 25.0), ("reactions_per_min", 5.0),
        ("cross_talk", 0.5), ("camera_cuts", True))),
    # A remote interview: each person in their own half of the frame.
    DemoCondition("split screen", 11, (("split_screen", True),)),
    # A walk-on guest sits down in the second half: the pose stage drops clips with three people.
    DemoCondition("third person", 12, (("third_person", True),)),
)

# Test-split L of the baselines logged by tasks/learning/evaluate.py, printed beside each model's L.
BASELINE_METRICS = {f"test_L_{name}": PREDICTOR_LABELS[name]
                    for name in (MEAN_POSE, NEAREST_NEIGHBOUR, MIMICRY)}
# The baselines whose FGD is printed beside each model's (tasks/learning/evaluate.py).
DISTRIBUTION_BASELINES = {name: PREDICTOR_LABELS[name]
                          for name in (MEAN_POSE, NEAREST_NEIGHBOUR, MIMICRY)}
# The paper's lr 0.01 with the demo's few epochs left the speaking model at the mean-pose
# baseline (test L 2.07 vs 2.05); 0.001 beat it clearly in the models study (1.85 vs 2.18).
# It is the README's recommended rate, every build's default (tasks/sources/build_config.py).
DEMO_LEARNING_RATE = RECOMMENDED_LEARNING_RATE


@dataclass(frozen=True)
class DemoConfig:
    """How big the demo is (the defaults' measured times: README, "Demo")."""

    rendered_episodes: int = 2
    episode_s: float = 20.0
    fast_episodes: int = 60
    max_epochs: int = 150
    seed: int = 0
    text: str = DEFAULT_TEXT
    broadcast_episodes: int = 1  # rendered episodes of each BROADCAST_CONDITIONS entry

    def __post_init__(self) -> None:
        problems = []
        if self.rendered_episodes < 1:
            problems.append(f"rendered episodes must be >= 1, got {self.rendered_episodes}")
        if self.broadcast_episodes < 0:
            problems.append("broadcast episodes (per condition) must be >= 0, got "
                            f"{self.broadcast_episodes}")
        if self.fast_episodes < 0:
            problems.append(f"fast episodes must be >= 0, got {self.fast_episodes}")
        if self.episode_s < 10.0:
            problems.append(f"episode length must be >= 10 s, got {self.episode_s}")
        if self.max_epochs < 1:
            problems.append(f"epochs must be >= 1, got {self.max_epochs}")
        if problems:
            raise ConfigError("demo: " + "; ".join(problems))

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> DemoConfig:
        try:
            return cls(
                rendered_episodes=int(env("GESTUREBOT_DEMO_EPISODES", environ)
                                      or cls.rendered_episodes),
                episode_s=float(env("GESTUREBOT_DEMO_EPISODE_S", environ) or cls.episode_s),
                fast_episodes=int(env("GESTUREBOT_DEMO_FAST_EPISODES", environ)
                                  or cls.fast_episodes),
                max_epochs=int(env("GESTUREBOT_DEMO_EPOCHS", environ) or cls.max_epochs),
                text=env("GESTUREBOT_DEMO_TEXT", environ) or cls.text,
                broadcast_episodes=int(env("GESTUREBOT_DEMO_BROADCAST", environ)
                                       or cls.broadcast_episodes),
            )
        except ValueError as exc:
            raise ConfigError(f"demo settings: {exc} (GESTUREBOT_DEMO_* take numbers)") from None

    @property
    def durations(self) -> tuple[float, float]:
        return self.episode_s, self.episode_s * 1.5

    def fast_show(self) -> SynthShowConfig:
        low, high = self.durations
        return SynthShowConfig(show=SHOW, n_episodes=max(self.fast_episodes, 1),
                               seed=self.seed + FAST_SEED_OFFSET, min_duration_s=low,
                               max_duration_s=high)

    def conditions(self) -> dict[int, str]:
        """The rendered episodes' seeds and the condition each seed films (plain first)."""
        seeds = {self.seed: PLAIN}
        if self.broadcast_episodes:
            seeds |= {self.seed + c.seed_offset: c.name for c in BROADCAST_CONDITIONS}
        return seeds

    def condition_of(self, video_id: str) -> str | None:
        """The condition of a rendered episode's video id (`<show>-<seed>-e<index>`), None
        for any other video (the fast-mode episodes)."""
        show, _, rest = video_id.partition("-")
        seed, _, index = rest.partition("-e")
        if show != SHOW or not seed.isdigit() or not index.isdigit():
            return None
        return self.conditions().get(int(seed))

    def broadcast_sources(self) -> list[dict[str, object]]:
        """The `[[sources]]` synth options of the broadcast conditions (none when off)."""
        if not self.broadcast_episodes:
            return []
        low, high = self.durations
        return [{"episodes": self.broadcast_episodes, "seed": self.seed + c.seed_offset,
                 "min_duration_s": low, "max_duration_s": high, **dict(c.options)}
                for c in BROADCAST_CONDITIONS]

    def manifest_text(self) -> str:
        low, high = self.durations
        return synth_manifest_text(
            SHOW, "The Synth Show (demo)", episodes=self.rendered_episodes, seed=self.seed,
            min_duration_s=low, max_duration_s=high, more_sources=self.broadcast_sources(),
            header=("# Written by `make demo` (flows/demo.py); "
                    "the full show: infra/shows/synth.toml"),
            sections=f"""[train]
learning_rate = {DEMO_LEARNING_RATE}
max_epochs = {self.max_epochs}
progress = false""")


@dataclass(frozen=True)
class DemoResult:
    promotions: tuple[PromotionResult, ...]
    synthesis: SynthesisResult
    report: ReportResult | None = None


@flow(name="demo")
def demo(manifest: str, fast_show: SynthShowConfig | None, text: str,
         data_root: str | None = None) -> DemoResult:
    """Fast-mode ground truth, then retrain (build + train + evaluate + promote), synthesize.

    Every build and training setting is in the demo's manifest, as for any show.
    """
    settings = resolve_settings(data_root)
    if fast_show is not None:
        write_synth_ground_truth(fast_show, settings)
    promotions = retrain(manifest, data_root)
    synthesis = synthesize(text=text, name="demo", data_root=data_root)
    # The build's dataset report again, now with the synthesized avatar as its preview.
    report = dataset_report.with_options(refresh_cache=True)(SHOW, settings)
    return DemoResult(tuple(promotions), synthesis, report)


def write_manifest(config: DemoConfig, settings: Settings) -> Path:
    """The demo's show manifest, beside the generated episodes (rewritten only on change)."""
    path = Path(synth_dir(settings, SHOW)).with_name(f"{SHOW}-demo.toml")
    text = config.manifest_text()
    if not path.exists() or path.read_text() != text:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return path


def print_distribution(name: str, metrics: dict[str, float]) -> None:
    """FGD and diversity beside L, and RESULT lines for the README (models/distribution.py)."""
    if "test_fgd" not in metrics:
        return
    baselines = ", ".join(f"{label} {metrics[f'test_fgd_{key}']:.3f}"
                          for key, label in DISTRIBUTION_BASELINES.items()
                          if f"test_fgd_{key}" in metrics)
    console.say(f"  FGD {metrics['test_fgd']:.3f} (baselines: {baselines}); diversity "
                f"{metrics['test_diversity']:.3f} (truth "
                f"{metrics.get('test_diversity_ground_truth', float('nan')):.3f}); speed "
                f"{metrics['test_speed_mean']:.3f} (truth "
                f"{metrics.get('test_speed_mean_ground_truth', float('nan')):.3f})")
    kind = name.removeprefix("gesturebot-")
    for key in ("test_L", "test_L_mean_pose", "test_L_nearest_neighbour", "test_L_mimicry",
                "test_fgd", "test_fgd_mean_pose", "test_fgd_nearest_neighbour",
                "test_fgd_mimicry", "test_diversity", "test_diversity_ground_truth"):
        if key in metrics:
            console.say(f"RESULT {kind}_{key}={metrics[key]:.4f}")


def print_events(name: str, metrics: dict[str, float]) -> None:
    """Gesture-event recall / precision / timing of the model beside the baselines and the
    truth (the detector's ceiling), and RESULT lines (tasks/learning/gesture_events.py)."""
    if "test_event_recall" not in metrics:
        return

    def number(key: str, unit: str = "") -> str:
        # undefined (NaN or not logged): no detections give no precision, no matches no timing
        value = metrics.get(key, float("nan"))
        return "-" if math.isnan(value) else f"{value:.3f}{unit}"

    def cell(suffix: str) -> str:
        return (f"{number(f'test_event_recall{suffix}')} / "
                f"{number(f'test_event_precision{suffix}')} / "
                f"{number(f'test_event_timing_s{suffix}', ' s')}")

    others = "; ".join(f"{label} {cell('_' + key)}" for key, label in
                       {**DISTRIBUTION_BASELINES, TRUTH: PREDICTOR_LABELS[TRUTH]}.items()
                       if f"test_event_recall_{key}" in metrics)
    console.say(f"  gesture events (recall / precision / timing, within 0.4 s): "
                f"{cell('')} ({others})")
    kind = name.removeprefix("gesturebot-")
    for key in ("test_event_recall", "test_event_precision", "test_event_timing_s",
                *(f"test_event_recall_{k}" for k in (*DISTRIBUTION_BASELINES, TRUTH))):
        if key in metrics:
            console.say(f"RESULT {kind}_{key}={metrics[key]:.4f}")


def _counted(counts: Mapping[str, int]) -> str:
    return ", ".join(f"{n} {reason}" for reason, n in
                     sorted(counts.items(), key=lambda item: (-item[1], item[0]))) or "none"


def condition_lines(verdicts: Mapping[str, ClipVerdicts]) -> list[str]:
    """Per condition: its videos and clips, what the speaker stage kept and dropped (by reason),
    what the pose stage kept and dropped (by reason) and the layouts it saw, and the speaker
    stage's video verdicts (paper IV-A, IV-B)."""
    lines = []
    for name, v in verdicts.items():
        closeups = f"; {v.closeup_frames} close-up frames left out" if v.closeup_frames else ""
        lines += [
            f"{name}: {v.videos} video{'s' if v.videos != 1 else ''}, {v.clips} clips",
            f"  speaker stage: {v.speaker_kept} kept; dropped: {_counted(v.speaker_dropped)}",
            f"  pose stage:    {v.pose_kept} kept ({v.usable_s:.1f} s usable); dropped: "
            f"{_counted(v.pose_dropped)}; layouts: {_counted(v.layouts)}{closeups}",
            f"  video verdicts: {_counted(v.verdicts)}",
        ]
    return lines


def print_conditions(settings: Settings, config: DemoConfig) -> None:
    """Per rendered condition, the speaker and pose stages' verdicts (clips / clip_poses /
    segmentations), and RESULT lines of the clips and usable clips per condition."""
    verdicts = clip_verdicts(settings, SHOW, config.condition_of)
    ordered = {name: verdicts[name] for name in config.conditions().values() if name in verdicts}
    if not ordered:
        return
    console.say(("rendered episodes, per condition (every clip: the `clip_status` view)",
                 "bold"))
    for line in condition_lines(ordered):
        console.say(line)
    for name, v in ordered.items():
        slug = re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_")
        console.say(f"RESULT demo_{slug}_clips={v.clips}")
        console.say(f"RESULT demo_{slug}_usable_clips={v.pose_kept}")


def print_summary(settings: Settings, result: DemoResult, seconds: float,
                  config: DemoConfig | None = None) -> None:
    rows = console.table(f"tables under {settings.data_root}",
                         [("table", {}), ("rows", {"justify": "right"})])
    for name, count in table_counts(settings).items():
        console.add_row(rows, name, count)
    console.show(rows)
    print_conditions(settings, config or DemoConfig())
    registry = mlflow_store.client(settings)
    for promotion in result.promotions:
        verdict = "promoted to champion" if promotion.promoted else "not promoted"
        run_id = registry.get_model_version(promotion.name, promotion.version).run_id
        metrics = registry.get_run(run_id).data.metrics
        baselines = ", ".join(
            f"{label} {metrics[key]:.4f}" for key, label in BASELINE_METRICS.items()
            if key in metrics)
        console.say(f"{promotion.name} v{promotion.version}: test L "
                    f"{promotion.candidate_L:.4f} (baselines: {baselines}); {verdict} "
                    f"({promotion.reason})")
        print_distribution(promotion.name, metrics)
        print_events(promotion.name, metrics)
    console.say(f"rendered episodes:   {synth_dir(settings, SHOW)}")
    console.say(f"synthesized avatar:  {result.synthesis.video}")
    console.say(f"Pepper timeline:     {result.synthesis.timeline}")
    if result.report is not None:
        console.say(f"dataset report:      {result.report.path}")
    console.say("query the tables:    .venv/bin/gesturebot query \"select speaker, count(*) "
                "as n from clips group by speaker\"")
    console.say(f"MLflow UI:           GESTUREBOT_DATA={settings.data_root} "
                ".venv/bin/python -m flows.services mlflow   # http://127.0.0.1:5000")
    console.say((f"demo finished in {seconds / 60:.1f} min", "bold green"))


def main() -> None:
    started = time.monotonic()
    config = DemoConfig.from_env()
    settings = resolve_settings()
    manifest = write_manifest(config, settings)
    try:
        with interruptible():
            state = run_flow(demo, settings, RunnerConfig.from_env(), manifest=str(manifest),
                             fast_show=config.fast_show() if config.fast_episodes else None,
                             text=config.text)
    except Interrupted as exc:
        console.error(exc)
        sys.stderr.flush()
        os._exit(INTERRUPTED_EXIT)  # not sys.exit: it would wait for the interrupted tasks
    if not state.is_completed():
        console.note(("demo failed: ", "bold red"), str(state.message))
        sys.exit(1)
    print_summary(settings, state.result(), time.monotonic() - started, config)


if __name__ == "__main__":
    main()
