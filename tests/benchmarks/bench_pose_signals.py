"""Benchmark: where the pose stage's arm errors come from, and which signals could flag them.

Synth Show two-shot episodes (the real generator, cached under the model cache, never
committed) go through the default pose stage; then every frame the stage wrote goes through
two more passes of the same landmarker, whose people are matched to the stage's by torso
centre:

* the **mirror** pass (the frame flipped left-right, `PlausibilityConfig.mirror_check`'s
  second opinion), VIDEO mode;
* the **crop** pass: per person, a square crop around the stage's own keypoints (`--crop-margin`
  times the larger side of their bounding box), upscaled to `--crop-size` px, through a VIDEO
  mode landmarker of its own (num_poses 1), mapped back to the frame.

Scored against the generator's truth (frame-persons whose 2D elbow or wrist is > 0.3 shoulder
widths from the truth are "bad", after the per-person constant offset bench_pose.py removes):

(a) the truth's definition: the per-person-per-clip median offset of each joint, how much of
    the bad set it explains (`bad_after_clip_offset`: bad frame-persons left once each clip's
    median offset is removed too), and the offset along the bone (the elbow along the upper
    arm, the wrist along the forearm) versus across it;
(b) the crop as a second estimate: its own bad share, how often crop and frame disagree and
    which is nearer the truth then, and the bad set if the crop's joints replaced the frame's
    where they disagree by > `--replace-at` shoulder widths (`bad_after_crop_replace`);
(c) every weak signal per frame-person (2D flicker, 3D jump, bone-length ratio to the
    person's shot median, elbow angle, visibility, 2D/3D disagreement, mirror and crop
    disagreement), alone and combined in a small classifier (sklearn gradient boosting)
    fitted on all episodes but one and scored on the held-out one (its own seed stream):
    recall at the threshold that flags 2% of the *training* episodes' good frame-persons,
    the false-flag rate that threshold gives on the held-out one, and the recall at the
    held-out episode's own 2% threshold (an oracle: `..._recall_own_threshold_...`).

Each pass's CPU per frame is printed (the cost a stage would pay for it).

    .venv/bin/python tests/benchmarks/bench_pose_signals.py [--episodes 4] [--seconds 24]
        [--crop-size 320] [--crop-margin 1.3] [--save DIR] [--load DIR]

--save DIR keeps the collected arrays (one .npz per episode); --load DIR scores saved ones
without running the landmarker again.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402

from storage_schemas.core.skeleton import SKELETON  # noqa: E402

_I = SKELETON.index
ARM = [_I(f"{s}_{j}") for s in ("left", "right") for j in ("elbow", "wrist")]
PARENT = {_I("left_elbow"): _I("left_shoulder"), _I("left_wrist"): _I("left_elbow"),
          _I("right_elbow"): _I("right_shoulder"), _I("right_wrist"): _I("right_elbow")}
LS, RS = _I("left_shoulder"), _I("right_shoulder")
BAD_AT = 0.3
TARGET_FALSE = 0.02
SIGNALS = ("flicker_2d", "jump_3d", "bone_ratio", "elbow_angle", "visibility", "disagree_2d3d",
           "mirror", "crop")


def episodes(n: int, seconds: float):
    """Plain two-shot episodes of bench_pose_conditions.py's show (seed 11), e000 first."""
    from tasks.pose.bundle import cache_dir
    from tasks.sources.synth_show import SynthShowConfig, generate_show

    config = SynthShowConfig(show="bench-plain", n_episodes=n, seed=11, min_duration_s=seconds,
                             max_duration_s=seconds)
    return generate_show(config, cache_dir() / "bench-media" / "conditions" / "plain",
                         workers=2)


def crop_box(kp2d: np.ndarray, width: int, height: int, margin: float
             ) -> tuple[int, int, int]:
    """(x0, y0, side) px of a square around one person's 12 keypoints (normalised)."""
    xs, ys = kp2d[:, 0] * width, kp2d[:, 1] * height
    cx, cy = 0.5 * (xs.min() + xs.max()), 0.5 * (ys.min() + ys.max())
    side = int(round(margin * max(xs.max() - xs.min(), ys.max() - ys.min(), 16.0)))
    return int(round(cx - side / 2)), int(round(cy - side / 2)), side


def cut_square(rgb: np.ndarray, x0: int, y0: int, side: int, size: int) -> np.ndarray:
    """The square [x0, x0 + side) x [y0, y0 + side) of the frame (black outside), resized."""
    import cv2

    height, width = rgb.shape[:2]
    out = np.zeros((side, side, 3), np.uint8)
    ax, ay = max(x0, 0), max(y0, 0)
    bx, by = min(x0 + side, width), min(y0 + side, height)
    if bx > ax and by > ay:
        out[ay - y0:by - y0, ax - x0:bx - x0] = rgb[ay:by, ax:bx]
    return np.ascontiguousarray(cv2.resize(out, (size, size), interpolation=cv2.INTER_CUBIC))


def collect(files, crop_size: int, crop_margin: float) -> dict[str, np.ndarray]:
    """The stage's people of one episode with the mirror and crop passes and the truth."""
    import polars as pl

    from tasks.gesture.keypoints import landmarks_to_keypoints
    from tasks.pose.batch import timestamp_ms
    from tasks.pose.bundle import ensure_pose_bundle
    from tasks.pose.decode import FrameRange, probe_video, sample_frames
    from tasks.pose.estimator import Detections, EstimatorConfig, MediaPipePoseEstimator
    from tasks.pose.native_log import filtered_native_stderr
    from tasks.pose.stage import PoseStageConfig
    from tasks.sources.synth_show import read_truth
    from tests.tasks.pose.media import estimate_episode

    truth = read_truth(files.folder)
    result, read = estimate_episode(files, truth, PoseStageConfig(), ("poses",))
    poses = read["poses"]
    print(f"# {files.video_id}: stage {1000 * result.cpu_s / max(result.frames_decoded, 1):.1f}"
          f" ms CPU/frame, {result.clips_kept}/{result.clips_judged} clips kept, "
          f"{poses.height} frame-persons, load {os.getloadavg()[0]:.1f}", flush=True)
    out: dict[str, list] = {k: [] for k in ("role", "frame", "clip", "shot", "kp2d", "kp3d",
                                             "vis", "implausible", "mirror", "crop", "truth")}
    rows = {role: poses.filter(pl.col("role") == role).sort("frame")
            for role in ("host", "guest")}
    needed = sorted(set(rows["host"]["frame"].to_list()))
    if not needed:
        return {}
    index_of = {role: {f: i for i, f in enumerate(r["frame"].to_list())}
                for role, r in rows.items()}
    kp2d = {role: np.stack(r["keypoints_2d"].to_numpy()).reshape(-1, 12, 2)
            for role, r in rows.items()}
    probe = probe_video(str(files.video))
    width, height = probe.width, probe.height
    aspect = height / width
    model = ensure_pose_bundle()
    mirrored: list[Detections] = []
    cropped: dict[str, list[Detections]] = {"host": [], "guest": []}
    cpu = {"mirror": 0.0, "crop": 0.0}
    wanted = set(needed)
    with filtered_native_stderr(), \
            MediaPipePoseEstimator(EstimatorConfig(), model) as mirror, \
            MediaPipePoseEstimator(EstimatorConfig(num_poses=1, inference_width=None),
                                   model) as crop_host, \
            MediaPipePoseEstimator(EstimatorConfig(num_poses=1, inference_width=None),
                                   model) as crop_guest:
        for frame, rgb in sample_frames(str(files.video), FrameRange(needed[0], needed[-1] + 1),
                                        max_width=EstimatorConfig().inference_width):
            if frame not in wanted:
                continue
            started = time.process_time()
            mirrored.append(mirror.estimate(np.ascontiguousarray(rgb[:, ::-1]),
                                            timestamp_ms(frame)).mirrored())
            cpu["mirror"] += time.process_time() - started
            started = time.process_time()
            h, w = rgb.shape[:2]
            for role, estimator in (("host", crop_host), ("guest", crop_guest)):
                x0, y0, side = crop_box(kp2d[role][index_of[role][frame]], w, h, crop_margin)
                found = estimator.estimate(cut_square(rgb, x0, y0, side, crop_size),
                                           timestamp_ms(frame))
                landmarks = found.landmarks.copy()
                landmarks[..., 0] = (x0 + landmarks[..., 0] * side) / w
                landmarks[..., 1] = (y0 + landmarks[..., 1] * side) / h
                cropped[role].append(Detections(landmarks, found.world, found.visibility))
            cpu["crop"] += time.process_time() - started
    n_frames = len(mirrored)
    for name, seconds in cpu.items():
        print(f"#   {name} pass: {1000 * seconds / max(n_frames, 1):.1f} ms CPU/frame "
              f"({'both people' if name == 'crop' else 'one frame'})", flush=True)
    for index, role in enumerate(("host", "guest")):
        r = rows[role]
        own = kp2d[role]
        for name, passes in (("mirror", mirrored), ("crop", cropped[role])):
            matched = np.full((r.height, 12, 2), np.nan, np.float32)
            for t, found in enumerate(passes):
                if found.count == 0:
                    continue
                kps = landmarks_to_keypoints(found.landmarks, found.visibility)[0]
                centre = own[t, [LS, RS, _I("left_hip"), _I("right_hip")]].mean(0)
                centres = kps[:, [LS, RS, _I("left_hip"), _I("right_hip")]].mean(1)
                distance = np.linalg.norm((centres - centre) * [1.0, aspect], axis=-1)
                width_t = np.linalg.norm((own[t, LS] - own[t, RS]) * [1.0, aspect])
                k = int(np.argmin(distance))
                if distance[k] <= 0.5 * width_t:
                    matched[t] = kps[k]
            out[name].append(matched)
        frames = r["frame"].to_numpy()
        out["role"].append(np.full(r.height, index))
        out["frame"].append(frames)
        out["clip"].append(np.unique(poses["clip_id"].to_numpy(), return_inverse=False)
                           .searchsorted(r["clip_id"].to_numpy()))
        out["shot"].append(r["shot"].to_numpy())
        out["kp2d"].append(own)
        out["kp3d"].append(np.stack(r["keypoints_3d"].to_numpy()).reshape(-1, 12, 3))
        out["vis"].append(np.stack(r["visibility"].to_numpy()).reshape(-1, 12))
        out["implausible"].append(r["implausible"].to_numpy().astype(bool))
        out["truth"].append(truth.arrays["keypoints_2d"][frames, index])
    arrays = {k: np.concatenate(v) for k, v in out.items()}
    arrays["aspect"] = np.array(aspect)
    arrays["cpu_ms"] = np.array([1000 * result.cpu_s / max(result.frames_decoded, 1),
                                 1000 * cpu["mirror"] / max(n_frames, 1),
                                 1000 * cpu["crop"] / max(n_frames, 1)])
    return arrays


def _segments(arrays: dict[str, np.ndarray]) -> list[np.ndarray]:
    """Row indices of each (person, clip, shot), frames increasing: one camera's view."""
    key = np.stack([arrays["role"], arrays["clip"], arrays["shot"]], axis=1)
    _, group = np.unique(key, axis=0, return_inverse=True)
    out = []
    for g in np.unique(group):
        rows = np.flatnonzero(group == g)
        out.append(rows[np.argsort(arrays["frame"][rows], kind="stable")])
    return out


def errors(arrays: dict[str, np.ndarray], estimate: np.ndarray, pixels: bool,
           per_clip: bool = False) -> np.ndarray:
    """(N, 4) elbow/wrist distances from the truth in shoulder widths, each person's constant
    offset per joint removed (per clip too with per_clip).

    pixels=False is bench_pose.py's scoring: normalised x / width and y / height, shoulder
    width in the same units (so a vertical error counts width / height = 16/9 times more than
    a horizontal one); pixels=True measures both in pixels (x and y in frame widths).
    """
    scale = np.array([1.0, float(arrays["aspect"])]) if pixels else np.array([1.0, 1.0])
    gt = arrays["truth"] * scale
    width = np.linalg.norm(gt[:, LS] - gt[:, RS], axis=-1)[:, None]
    diff = (estimate[:, ARM] - arrays["truth"][:, ARM]) * scale
    out = np.full(diff.shape[:2], np.nan)
    groups = ([np.flatnonzero(arrays["role"] == r) for r in (0, 1)] if not per_clip else
              [np.flatnonzero((arrays["role"] == r) & (arrays["clip"] == c))
               for r in (0, 1) for c in np.unique(arrays["clip"])])
    # each estimate's own constant offset, as bench_pose.py removes it from what it scores
    for rows in groups:
        if len(rows) == 0:
            continue
        offset = np.median(diff[rows], axis=0)
        out[rows] = np.linalg.norm(diff[rows] - offset, axis=-1) / np.maximum(width[rows], 1e-6)
    return out


def signals(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """(N, len(SIGNALS)) every weak signal per frame-person (NaN where one is not defined)."""
    from scipy.ndimage import median_filter

    from tasks.pose.plausibility import BONES, bone_lengths, elbow_angles_deg

    del BONES
    n = len(arrays["frame"])
    out = np.full((n, len(SIGNALS)), np.nan)
    scale = np.array([1.0, float(arrays["aspect"])])
    kp2d, kp3d = arrays["kp2d"] * scale, arrays["kp3d"]
    for rows in _segments(arrays):
        points, body = kp2d[rows], kp3d[rows]
        width = float(np.median(np.linalg.norm(points[:, LS] - points[:, RS], axis=-1)))
        width = max(width, 1e-6)
        size = min(7, len(rows))
        smooth = median_filter(points[:, ARM], size=(size, 1, 1), mode="nearest")
        out[rows, 0] = np.linalg.norm(points[:, ARM] - smooth, axis=-1).max(1) / width
        smooth3 = median_filter(body[:, ARM], size=(size, 1, 1), mode="nearest")
        out[rows, 1] = np.linalg.norm(body[:, ARM] - smooth3, axis=-1).max(1)
        lengths = bone_lengths(body)
        out[rows, 2] = np.abs(lengths / np.maximum(np.median(lengths, 0), 1e-6) - 1).max(1)
        out[rows, 3] = elbow_angles_deg(body).min(1)
        out[rows, 4] = arrays["vis"][rows][:, ARM].min(1)
        # 2D/3D disagreement: a per-segment linear map of the hip-centred 3D body onto the 2D
        # one (relative to its hip midpoint): a weak-perspective camera; arm residuals
        hips = [_I("left_hip"), _I("right_hip")]
        rel = points - points[:, hips].mean(1, keepdims=True)
        design = body.reshape(-1, 3)
        target = rel.reshape(-1, 2)
        fit, *_ = np.linalg.lstsq(np.c_[design, np.ones(len(design))], target, rcond=None)
        predicted = (np.c_[design, np.ones(len(design))] @ fit).reshape(rel.shape)
        out[rows, 5] = np.linalg.norm(predicted[:, ARM] - rel[:, ARM], axis=-1).max(1) / width
        for column, name in ((6, "mirror"), (7, "crop")):
            other = arrays[name][rows] * scale
            distance = np.linalg.norm(points[:, ARM] - other[:, ARM], axis=-1) / width
            out[rows, column] = np.where(np.isnan(distance).all(1), np.nan,
                                         np.nanmax(np.nan_to_num(distance, nan=0.0), axis=1))
    return out


def recall_at(scores: np.ndarray, bad: np.ndarray, false: float = TARGET_FALSE,
              higher_is_worse: bool = True) -> tuple[float, float]:
    """(recall, threshold) of the threshold that flags `false` of the good frame-persons."""
    s = np.nan_to_num(scores if higher_is_worse else -scores, nan=-np.inf)
    threshold = float(np.quantile(s[~bad], 1 - false))
    return float((s[bad] > threshold).mean()), threshold


def analyse(all_arrays: list[dict[str, np.ndarray]]) -> None:
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.linear_model import LogisticRegression

    for pixels in (False, True):
        name = "px" if pixels else "norm"
        bad = total = after_clip = 0
        for arrays in all_arrays:
            e = errors(arrays, arrays["kp2d"], pixels)
            b = (e > BAD_AT).any(1)
            bad, total = bad + int(b.sum()), total + len(b)
            after_clip += int(((errors(arrays, arrays["kp2d"], pixels, per_clip=True) > BAD_AT)
                               .any(1)).sum())
        print(f"# ({name}) {bad} of {total} frame-persons bad; after each clip's own median "
              f"offset also removed: {after_clip}")
        print(f"RESULT bad_fraction_{name}={bad / max(total, 1):.3f}")
        print(f"RESULT bad_after_clip_offset_{name}={after_clip / max(bad, 1):.3f}")
    # (a) along vs across the bone, and where the per-clip offsets point
    along, across, vertical = [], [], []
    for arrays in all_arrays:
        scale = np.array([1.0, float(arrays["aspect"])])
        gt = arrays["truth"] * scale
        width = np.linalg.norm(gt[:, LS] - gt[:, RS], axis=-1)
        e = errors(arrays, arrays["kp2d"], True)
        b = e > BAD_AT
        diff = (arrays["kp2d"][:, ARM] - arrays["truth"][:, ARM]) * scale
        for k, joint in enumerate(ARM):
            bone = gt[:, joint] - gt[:, PARENT[joint]]
            unit = bone / np.maximum(np.linalg.norm(bone, axis=-1, keepdims=True), 1e-9)
            d = diff[:, k] / width[:, None]
            rows = b[:, k]
            along.append(np.abs((d * unit).sum(-1))[rows])
            across.append(np.abs(d[:, 0] * unit[:, 1] - d[:, 1] * unit[:, 0])[rows])
            vertical.append(np.abs(d[:, 1])[rows] / np.maximum(np.linalg.norm(d, axis=-1)[rows],
                                                                1e-9))
    along_all, across_all = np.concatenate(along), np.concatenate(across)
    print(f"# (a) bad joints (px): median |along the bone| {np.median(along_all):.3f}, "
          f"|across| {np.median(across_all):.3f} shoulder widths; share mostly along "
          f"{(along_all > across_all).mean():.2f}; median |vertical| share of the error "
          f"{np.median(np.concatenate(vertical)):.2f}")
    clip_offsets = []
    for arrays in all_arrays:
        scale = np.array([1.0, float(arrays["aspect"])])
        gt = arrays["truth"] * scale
        width = np.linalg.norm(gt[:, LS] - gt[:, RS], axis=-1)
        diff = (arrays["kp2d"][:, ARM] - arrays["truth"][:, ARM]) * scale / width[:, None, None]
        for r in (0, 1):
            person = np.median(diff[arrays["role"] == r], axis=0)
            for c in np.unique(arrays["clip"]):
                rows = (arrays["role"] == r) & (arrays["clip"] == c)
                if rows.sum() >= 10:
                    clip_offsets.append(np.linalg.norm(np.median(diff[rows], 0) - person, axis=-1))
    offsets = np.array(clip_offsets)
    print(f"# (a) per-clip median offset beyond the person's constant one (px, shoulder widths):"
          f" median {np.median(offsets):.3f}, p90 {np.quantile(offsets, 0.9):.3f}, "
          f"share > 0.3 {(offsets > BAD_AT).mean():.3f} of {offsets.size} clip-joints")
    # (b) the crop as a second estimate
    for pixels in (False, True):
        name = "px" if pixels else "norm"
        n_bad = n_crop_bad = n_after = n_dis = n_crop_nearer = n_seen = 0
        for arrays in all_arrays:
            own = errors(arrays, arrays["kp2d"], pixels)
            crop = errors(arrays, np.where(np.isnan(arrays["crop"]), arrays["kp2d"],
                                           arrays["crop"]), pixels)
            seen = ~np.isnan(arrays["crop"][:, ARM, 0])
            n_seen += int(seen.all(1).sum())
            n_bad += int((own > BAD_AT).any(1).sum())
            n_crop_bad += int((crop > BAD_AT).any(1).sum())
            scale = np.array([1.0, float(arrays["aspect"])])
            w = np.linalg.norm((arrays["kp2d"][:, LS] - arrays["kp2d"][:, RS]) * scale, axis=-1)
            dis = np.linalg.norm((arrays["kp2d"][:, ARM] - arrays["crop"][:, ARM]) * scale,
                                 axis=-1) / w[:, None]
            disagree = np.nan_to_num(dis, nan=0.0) > REPLACE_AT[0]
            n_dis += int(disagree.sum())
            n_crop_nearer += int((crop < own)[disagree].sum())
            use_crop = np.zeros(arrays["kp2d"].shape[:2], bool)
            use_crop[:, ARM] = disagree
            replaced = errors(arrays, np.where(use_crop[..., None], arrays["crop"],
                                               arrays["kp2d"]), pixels)
            n_after += int((replaced > BAD_AT).any(1).sum())
        print(f"# (b, {name}) crop found the person in {n_seen} frame-persons; bad: frame "
              f"{n_bad}, crop {n_crop_bad}; joints disagreeing > {REPLACE_AT[0]}: {n_dis}, "
              f"crop nearer the truth in {n_crop_nearer}")
        print(f"RESULT crop_bad_{name}={n_crop_bad}")
        print(f"RESULT frame_bad_{name}={n_bad}")
        print(f"RESULT bad_after_crop_replace_{name}={n_after}")
    # (c) signals alone and combined, held out by episode
    for pixels in (False, True):
        name = "px" if pixels else "norm"
        feats = [signals(a) for a in all_arrays]
        bads = [(errors(a, a["kp2d"], pixels) > BAD_AT).any(1) for a in all_arrays]
        x, y = np.concatenate(feats), np.concatenate(bads)
        flags = np.concatenate([a["implausible"] for a in all_arrays])
        print(f"# (c, {name}) {int(y.sum())} bad of {len(y)}; today's flag: recall "
              f"{flags[y].mean():.3f}, false {flags[~y].mean():.4f}")
        for k, signal in enumerate(SIGNALS):
            recall, _ = recall_at(x[:, k], y, higher_is_worse=signal not in
                                  ("elbow_angle", "visibility"))
            print(f"#   {signal}: recall {recall:.3f} at 2% false (all episodes, oracle)")
        for model_name, make in (
                ("gbm", lambda: HistGradientBoostingClassifier(
                    max_iter=150, max_depth=3, learning_rate=0.05, random_state=0)),
                ("logistic", lambda: LogisticRegression(max_iter=2000, C=1.0))):
            caught = bads_total = false_n = good_total = caught_own = 0
            for held in range(len(all_arrays)):
                train = [i for i in range(len(all_arrays)) if i != held]
                xt, yt = np.concatenate([feats[i] for i in train]), np.concatenate(
                    [bads[i] for i in train])
                xt = _prepare(xt, xt)
                xh = _prepare(feats[held], np.concatenate([feats[i] for i in train]))
                model = make().fit(xt, yt)
                threshold = np.quantile(model.predict_proba(xt)[:, 1][~yt], 1 - TARGET_FALSE)
                score = model.predict_proba(xh)[:, 1]
                yh = bads[held]
                caught += int((score[yh] > threshold).sum())
                # the held-out episode's own 2% threshold (an oracle): is the signal too weak,
                # or does only the threshold not carry?
                own = np.quantile(score[~yh], 1 - TARGET_FALSE)
                caught_own += int((score[yh] > own).sum())
                bads_total += int(yh.sum())
                false_n += int((score[~yh] > threshold).sum())
                good_total += int((~yh).sum())
            print(f"RESULT classifier_{model_name}_recall_{name}={caught / max(bads_total, 1):.3f}")
            print(f"RESULT classifier_{model_name}_false_rate_{name}="
                  f"{false_n / max(good_total, 1):.4f}")
            print(f"RESULT classifier_{model_name}_recall_own_threshold_{name}="
                  f"{caught_own / max(bads_total, 1):.3f}")


REPLACE_AT = [0.3]


def _prepare(x: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Signals with NaN replaced by the reference's column medians plus missing-value columns
    (logistic regression takes no NaN; the trees do not mind)."""
    medians = np.nanmedian(reference, axis=0)
    filled = np.where(np.isnan(x), medians, x)
    return np.c_[filled, np.isnan(x).astype(float)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--seconds", type=float, default=24.0)
    parser.add_argument("--crop-size", type=int, default=320)
    parser.add_argument("--crop-margin", type=float, default=1.3)
    parser.add_argument("--replace-at", type=float, default=0.3,
                        help="shoulder widths of crop/frame disagreement where the crop wins")
    parser.add_argument("--save", type=Path, default=None)
    parser.add_argument("--load", type=Path, default=None)
    args = parser.parse_args()
    REPLACE_AT[0] = args.replace_at
    print(f"# {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at start")
    collected = []
    if args.load is not None:
        for path in sorted(args.load.glob("*.npz")):
            with np.load(path) as data:
                collected.append({k: data[k] for k in data.files})
    else:
        for files in episodes(args.episodes, args.seconds):
            arrays = collect(files, args.crop_size, args.crop_margin)
            if not arrays:
                continue
            collected.append(arrays)
            if args.save is not None:
                args.save.mkdir(parents=True, exist_ok=True)
                np.savez_compressed(args.save / f"{files.video_id}.npz", **arrays)
    cpu = np.array([a["cpu_ms"] for a in collected])
    print(f"RESULT cpu_ms_per_frame_stage={cpu[:, 0].mean():.1f} ms")
    print(f"RESULT cpu_ms_per_frame_mirror={cpu[:, 1].mean():.1f} ms")
    print(f"RESULT cpu_ms_per_frame_crop_both={cpu[:, 2].mean():.1f} ms")
    analyse(collected)
    print(f"# load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
