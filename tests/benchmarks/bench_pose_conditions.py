"""Benchmark: the pose stage on broadcast conditions, scored against the Synth Show's truth.

Episodes of each kind (the real generator with its filming options, cached under the model
cache, never committed), their speaker turns as clips, through `estimate_video_poses`:

* split screen (`split_screen=True`): the share of the clips' frames with both people written
  (`split_both_fraction`, target >= 0.95) and of those, the share with host and guest the right
  way round (`split_roles_right`, >= 0.99: each written person's belly nearer their own truth),
  beside the same episode with layouts off (`split_both_fraction_layout_off`, the baseline);
* camera cuts (`camera_cuts=True`): PySceneDetect as the stage runs it (160 px colour thumbnails
  of every frame) against the truth's cuts, precision / recall at +-1 frame (`cut_precision`,
  `cut_recall`, >= 0.95), and the close-up frames the stage left out (`closeup_recall`: of the
  clips' close-up frames, the share in `closeup_frames`);
* a walk-on third person (`third_person=True`), the stage's default tracking pass (2 poses,
  `--third-num-poses` to change it) and its people-counting pass (tasks/pose/crowd.py;
  `--no-crowd` turns it off, the baseline): of the clips with the third person in > 20% of
  their frames, the share dropped as "more than two people" (`third_dropped`, target 1.0),
  and of the clips without, the share dropped so (`two_shot_wrongly_dropped`, target 0);
  the two-shot episodes of the other kinds count as clips without too;
* the plain two-shot: the implausible flag (`implausible_recall` on frame-persons whose elbow or
  wrist is > 0.3 shoulder widths from the truth, `implausible_false_rate` on the others: the
  same scoring as bench_pose.py --before-after), and the share of the clips' frames with both
  people written at num_poses 2 and 4 (`plain_both_fraction_num_poses{2,4}`: whether up to 4
  people can be the default) with the stage's wall time; also the recall on gross errors only
  (`implausible_recall_over_0.5`: frame-persons > 0.5 shoulder widths off), and both scored
  with errors and shoulder widths in pixels (`implausible_recall_px`,
  `implausible_false_rate_px`; the first ones measure in normalised x / width, y / height,
  where a vertical error counts 16/9 times a horizontal one).

`--mirror` turns on the plausibility check's mirrored second opinion
(`PlausibilityConfig.mirror_check`); `--no-redetect` turns off the re-detection of people the
tracking landmarker lost (`EstimatorConfig.redetect`, the baseline). Each stage run prints its
CPU per frame and the frames where a re-detection added someone.

    .venv/bin/python tests/benchmarks/bench_pose_conditions.py [--seconds 30] [--episodes 1]
        [--kinds split,cuts,third,plain] [--third-num-poses 2] [--no-crowd] [--mirror]
        [--no-redetect] [--crowd-every 5]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402
import polars as pl  # noqa: E402

from storage_schemas.core.skeleton import SKELETON  # noqa: E402
from tasks.pose.bundle import cache_dir, ensure_pose_bundle  # noqa: E402
from tasks.pose.crowd import CrowdConfig  # noqa: E402
from tasks.pose.estimator import EstimatorConfig  # noqa: E402
from tasks.pose.layout import LayoutConfig  # noqa: E402
from tasks.pose.plausibility import PlausibilityConfig  # noqa: E402
from tasks.pose.stage import PoseStageConfig  # noqa: E402
from tests.benchmarks.bench_pose import flag_scores  # noqa: E402
from tests.tasks.pose.media import estimate_episode  # noqa: E402

KINDS = {"split": {"split_screen": True}, "cuts": {"camera_cuts": True},
         "third": {"third_person": True}, "plain": {}}


def episodes(kind: str, seconds: float, n: int):
    from tasks.sources.synth_show import SynthShowConfig, generate_show

    config = SynthShowConfig(show=f"bench-{kind}", n_episodes=n, seed=11,
                             min_duration_s=seconds, max_duration_s=seconds, **KINDS[kind])
    return generate_show(config, cache_dir() / "bench-media" / "conditions" / kind, workers=2)


# Clips of episodes with no third person at all (every kind but "third") that went through the
# stage with the people count on, and those of them dropped as "more than two people".
NO_THIRD = {"clips": 0, "dropped": 0}


def run_stage(files, truth, config: PoseStageConfig, no_third: bool = True
              ) -> tuple[pl.DataFrame, pl.DataFrame, float]:
    """(poses, clip_poses, seconds) of one episode through the stage, in a fresh data root.

    no_third: the episode has no third person (its clips are tallied in NO_THIRD)."""
    started = time.perf_counter()
    result, read = estimate_episode(files, truth, config, ("poses", "clip_poses"))
    seconds = time.perf_counter() - started
    poses, verdicts = read["poses"], read["clip_poses"]
    if no_third and config.crowd.enabled:
        NO_THIRD["clips"] += verdicts.height
        NO_THIRD["dropped"] += verdicts.filter(
            pl.col("drop_reason") == "more than two people").height
    print(f"# {files.video_id}: {result.frames_decoded} frames, {seconds:.1f} s, "
          f"{1000 * result.cpu_s / max(result.frames_decoded, 1):.1f} ms CPU/frame, "
          f"{result.clips_kept}/{result.clips_judged} kept, dropped {result.drop_reasons}, "
          f"re-detected {result.frames_redetected}/{result.frames_redetect_tried} frames, "
          f"load {os.getloadavg()[0]:.1f}", flush=True)
    return poses, verdicts, seconds


def clip_frames(truth) -> dict[str, np.ndarray]:
    """Each clip's 25 fps frames, as the stage chooses them."""
    from tasks.pose.decode import FrameRange
    from tasks.sources.synth_show.tables import clip_id

    n = int(truth.document["n_frames"])
    out = {}
    for turn in truth.document["turns"]:
        span = FrameRange.of_span(float(turn["start_s"]), float(turn["end_s"]))
        out[clip_id(truth.video_id, int(turn["index"]))] = np.arange(span.first,
                                                                     min(span.stop, n))
    return out


def roles_right(poses: pl.DataFrame, truth) -> tuple[int, int]:
    """(frames with host and guest each nearer their own truth, frames written)."""
    belly = SKELETON.index("belly")
    gt = truth.arrays["keypoints_2d"][:, :, belly]  # (frames, 2, 2)
    est = {}
    for role in ("host", "guest"):
        rows = poses.filter(pl.col("role") == role).sort("clip_id", "frame")
        est[role] = (rows["frame"].to_numpy(),
                     np.stack(rows["keypoints_2d"].to_numpy())[:, 2 * belly:2 * belly + 2]
                     if rows.height else np.zeros((0, 2)))
    frames = est["host"][0]
    if len(frames) == 0:
        return 0, 0
    right = np.ones(len(frames), bool)
    for index, role in enumerate(("host", "guest")):
        own = np.linalg.norm(est[role][1] - gt[frames, index], axis=-1)
        other = np.linalg.norm(est[role][1] - gt[frames, 1 - index], axis=-1)
        right &= own < other
    return int(right.sum()), len(frames)


def score_split(files_list, base: PoseStageConfig) -> None:
    from tasks.sources.synth_show import read_truth

    totals = {"on": [0, 0], "off": [0, 0]}
    right = [0, 0]
    for files in files_list:
        truth = read_truth(files.folder)
        n_clip = sum(len(f) for f in clip_frames(truth).values())
        for name, layout in (("on", LayoutConfig()), ("off", LayoutConfig(detect=False))):
            poses, verdicts, _ = run_stage(files, truth, dataclasses.replace(base, layout=layout))
            written = poses.filter(pl.col("role") == "host").height
            totals[name][0] += written
            totals[name][1] += n_clip
            if name == "on":
                print(f"#   layouts {verdicts['layout'].unique().to_list()}, panels "
                      f"{poses['panel'].unique().to_list()}")
                r, n = roles_right(poses, truth)
                right[0] += r
                right[1] += n
    print(f"RESULT split_both_fraction={totals['on'][0] / max(totals['on'][1], 1):.3f}")
    print(f"RESULT split_both_fraction_layout_off="
          f"{totals['off'][0] / max(totals['off'][1], 1):.3f}")
    print(f"RESULT split_roles_right={right[0] / max(right[1], 1):.4f}")


def detected_cuts(media: Path) -> list[int]:
    from tasks.pose.batch import colour_thumbnail
    from tasks.pose.decode import FrameRange, probe_video, sample_frames
    from tasks.pose.shots import CutDetector, ShotConfig

    probe = probe_video(str(media))
    detector = CutDetector(ShotConfig())
    for frame, rgb in sample_frames(str(media), FrameRange(0, probe.n_frames or 0), 640):
        detector.add(frame, colour_thumbnail(rgb))
    return detector.finish()


def score_cuts(files_list, base: PoseStageConfig) -> None:
    from tasks.sources.synth_show import read_truth

    hits_p = hits_r = n_found = n_true = 0
    close_truth = close_found = 0
    for files in files_list:
        truth = read_truth(files.folder)
        true_cuts = np.asarray(truth.document["cuts"], np.int64)
        found = np.asarray(detected_cuts(files.video), np.int64)
        print(f"#   {files.video_id}: truth cuts {true_cuts.tolist()}, found {found.tolist()}")
        n_found += len(found)
        n_true += len(true_cuts)
        hits_p += sum(bool(len(true_cuts)) and np.abs(true_cuts - f).min() <= 1 for f in found)
        hits_r += sum(bool(len(found)) and np.abs(found - c).min() <= 1 for c in true_cuts)
        _, verdicts, _ = run_stage(files, truth, base)
        view = truth.arrays["view"]
        by_clip = {r["clip_id"]: r for r in verdicts.to_dicts()}
        for clip, frames in clip_frames(truth).items():
            close_truth += int(np.isin(view[frames], (1, 2)).sum())
            row = by_clip.get(clip)
            if row is not None:
                close_found += int(row["closeup_frames"])
        print(f"#   layouts {verdicts['layout'].to_list()}")
    print(f"# cuts: {n_true} true, {n_found} found")
    print(f"RESULT cut_precision={hits_p / max(n_found, 1):.3f}")
    print(f"RESULT cut_recall={hits_r / max(n_true, 1):.3f}")
    print(f"RESULT closeup_recall={close_found / max(close_truth, 1):.3f}")


def score_third(files_list, base: PoseStageConfig, num_poses: int) -> None:
    from tasks.sources.synth_show import read_truth

    config = dataclasses.replace(base, estimator=dataclasses.replace(base.estimator,
                                                                     num_poses=num_poses))
    with_third = dropped_third = without = wrongly = kept_without = 0
    for files in files_list:
        truth = read_truth(files.folder)
        present = truth.arrays["third_present"]
        _, verdicts, _ = run_stage(files, truth, config, no_third=False)
        by_clip = {r["clip_id"]: r for r in verdicts.to_dicts()}
        for clip, frames in clip_frames(truth).items():
            row = by_clip[clip]
            share = float(present[frames].mean()) if len(frames) else 0.0
            more = row["drop_reason"] == "more than two people"
            if share > 0.2:
                with_third += 1
                dropped_third += more
            elif share == 0:
                without += 1
                wrongly += more
                kept_without += bool(row["kept"])
            print(f"#   {clip}: third in {share:.0%}, kept={row['kept']} "
                  f"reason={row['drop_reason']}")
    print(f"# third person: {with_third} clips with, {without} without "
          f"({kept_without} of those kept); num_poses={num_poses}")
    print(f"RESULT third_dropped={dropped_third / max(with_third, 1):.3f}")
    print(f"RESULT two_shot_wrongly_dropped={wrongly / max(without, 1):.3f}")


def score_plain(files_list, base: PoseStageConfig) -> None:
    from tasks.sources.synth_show import read_truth

    bad = good = gross = 0
    recall_sum = false_sum = gross_sum = 0.0
    px = [0.0, 0.0, 0, 0]  # the same scored in pixels: recall sum, false sum, n bad, n good
    both = {2: [0, 0, 0.0], 4: [0, 0, 0.0]}  # frames written, clip frames, seconds
    for files in files_list:
        truth = read_truth(files.folder)
        n_clip = sum(len(f) for f in clip_frames(truth).values())
        for num_poses in (2, 4):
            config = dataclasses.replace(base, estimator=dataclasses.replace(
                base.estimator, num_poses=num_poses))
            poses, _, seconds = run_stage(files, truth, config)
            both[num_poses][0] += poses.filter(pl.col("role") == "host").height
            both[num_poses][1] += n_clip
            both[num_poses][2] += seconds
            if num_poses != base.estimator.num_poses:
                continue
            recall, false_rate, n_bad, n_good = flag_scores(poses, truth)
            if n_bad:
                recall_sum += recall * n_bad
            false_sum += false_rate * n_good
            bad, good = bad + n_bad, good + n_good
            gross_recall, _, n_gross, _ = flag_scores(poses, truth, bad_at=0.5)
            if n_gross:
                gross_sum += gross_recall * n_gross
            gross += n_gross
            recall_px, false_px, n_bad_px, n_good_px = flag_scores(poses, truth, pixels=True)
            px[0] += 0.0 if not n_bad_px else recall_px * n_bad_px
            px[1] += false_px * n_good_px
            px[2], px[3] = px[2] + n_bad_px, px[3] + n_good_px
    print(f"# implausible flag: {bad} bad frame-persons, {good} good, {gross} > 0.5 off")
    print(f"RESULT implausible_recall={recall_sum / max(bad, 1):.3f}")
    print(f"RESULT implausible_false_rate={false_sum / max(good, 1):.4f}")
    print(f"RESULT implausible_recall_over_0.5={gross_sum / max(gross, 1):.3f}")
    print(f"# scored in pixels (flag_scores(pixels=True)): {px[2]} bad, {px[3]} good")
    print(f"RESULT implausible_recall_px={px[0] / max(px[2], 1):.3f}")
    print(f"RESULT implausible_false_rate_px={px[1] / max(px[3], 1):.4f}")
    for num_poses, (written, total, seconds) in both.items():
        print(f"RESULT plain_both_fraction_num_poses{num_poses}={written / max(total, 1):.3f}")
        print(f"RESULT plain_seconds_num_poses{num_poses}={seconds:.1f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="episode length")
    parser.add_argument("--episodes", type=int, default=1, help="episodes per kind")
    parser.add_argument("--kinds", default=",".join(KINDS), help="which kinds, comma-separated")
    parser.add_argument("--third-num-poses", type=int,
                        default=EstimatorConfig().num_poses)
    parser.add_argument("--no-crowd", action="store_true",
                        help="without the people-counting pass (the baseline)")
    parser.add_argument("--crowd-every", type=int, default=CrowdConfig().every_frames,
                        help="count the people in every n-th frame (CrowdConfig.every_frames)")
    parser.add_argument("--mirror", action="store_true",
                        help="with the plausibility check's mirrored second opinion")
    parser.add_argument("--no-redetect", action="store_true",
                        help="without re-detecting people the tracker lost (the baseline)")
    parser.add_argument("--workers", type=int, default=PoseStageConfig().workers)
    args = parser.parse_args()
    ensure_pose_bundle()
    base = PoseStageConfig(workers=args.workers,
                           estimator=EstimatorConfig(redetect=not args.no_redetect),
                           crowd=CrowdConfig(every_frames=args.crowd_every),
                           plausibility=PlausibilityConfig(mirror_check=args.mirror))
    if args.no_crowd:
        base = dataclasses.replace(base, crowd=CrowdConfig(enabled=False))
    print(f"# {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at start")
    for kind in args.kinds.split(","):
        started = time.perf_counter()
        files_list = episodes(kind, args.seconds, args.episodes)
        print(f"# {kind}: {len(files_list)} episode(s) ready in "
              f"{time.perf_counter() - started:.0f} s", flush=True)
        if kind == "split":
            score_split(files_list, base)
        elif kind == "cuts":
            score_cuts(files_list, base)
        elif kind == "third":
            score_third(files_list, base, args.third_num_poses)
        else:
            score_plain(files_list, base)
    if NO_THIRD["clips"]:
        print(f"# clips of the episodes without a third person: {NO_THIRD['clips']}, dropped as "
              f"more than two people: {NO_THIRD['dropped']}")
        print(f"RESULT no_third_wrongly_dropped={NO_THIRD['dropped'] / NO_THIRD['clips']:.3f}")
    print(f"# load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
