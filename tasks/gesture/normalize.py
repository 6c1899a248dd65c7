"""Rotation and the three normalisations of the paper's 12 keypoints (IV-D/E), their inverses,
and the `normalize_poses` stage (poses -> poses_normalized + normalization_stats).

Frame: the paper's, z up (`tasks.gesture.keypoints` documents how MediaPipe world landmarks
get there).
Arrays are ``K (..., 12, 3)`` with keypoints in `SKELETON.names` order; every function is
vectorised over the leading axes, keeps float32 input in float32 (float64 otherwise) and never
returns NaN.

* `rotate` (eq. 1-2): theta is the anticlockwise angle about z that turns the projection of
  (left shoulder - right shoulder) on the XOY plane onto +x, so afterwards the shoulders have
  equal y and x_left > x_right: theta = -atan2(dy, dx) in (-pi, pi]; `unrotate` undoes it.
* `normalize_individual` (eq. 3): per frame and axis, (k - min) / (max - min) over the 12
  keypoints: always in [0, 1].
* `normalize_global`: the same with per-axis K_min/K_max from the TRAINING split only
  (`compute_global_stats`, stored as the `normalization_stats` table). Training frames land in
  [0, 1]; val/test frames use the training stats and MAY fall outside [0, 1] (a bigger person or
  a wider gesture than any seen in training). That is expected and neither clipped nor flagged:
  clipping would distort exactly the frames the evaluation must see as they are.
* `normalize_vector`: every keypoint as the unit vector from its parent (`SKELETON.parents`);
  the root (belly) is (0, 0, 0). Invariant to translation, uniform scale and, after `rotate`,
  rotation about z. `vectors_to_coordinates` rebuilds coordinates from bone lengths.

Degenerate input is flagged per frame (`Flag`), never propagated as NaN:

* NON_FINITE: NaN/inf anywhere in the frame -> the whole output frame is 0, theta 0.
* COINCIDENT_SHOULDERS: the shoulders' XOY projection is shorter than `eps` -> rotation is
  undefined: theta = 0 and the frame is left unrotated.
* ZERO_LENGTH_BONE (vector): a bone shorter than `eps` -> that keypoint's vector is (0, 0, 0).
* ZERO_RANGE (individual): an axis with max - min <= `eps` -> that axis is 0 in the frame.
* LOW_VISIBILITY: a gesture keypoint's visibility is below `min_visibility`
  (`visibility_flags`); the values are computed as usual.

A frame is valid when its flags are 0. `eps` is absolute, in the input's unit (metres here).

Speed: numpy's inner loops are slow on a trailing axis of 3, so the kernels work on blocks of
`CHUNK_FRAMES` frames transposed to (12, 3, frames): long contiguous loops that stay in cache
(~4x faster than operating on (frames, 12, 3) directly; tests/benchmarks/bench_normalize.py).
"""

from __future__ import annotations

import datetime as dt
import enum
import hashlib
import json
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import polars as pl
from prefect import get_run_logger, task
from tqdm import tqdm

from storage_schemas import io
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import FRAME_DIM, N_KEYPOINTS, SKELETON
from storage_schemas.core.vocab import GLOBAL, INDIVIDUAL, METHODS, TRAIN, VECTOR
from tasks.core.caching import code_version, stage_cache
from tasks.core.retries import transient_only
from tasks.core.splits import SplitConfig, split_of

log = logging.getLogger(__name__)

EPS = 1e-6  # metres: far below MediaPipe's ~mm resolution, far above float32 noise at 1 m
CHUNK_FRAMES = 16384  # (12, 3, 16384) float32 = 2.4 MB: a block stays in L2/L3 cache

Method = str  # one of storage_schemas.core.vocab.METHODS

_LEFT_SHOULDER = SKELETON.index("left_shoulder")
_RIGHT_SHOULDER = SKELETON.index("right_shoulder")
_PARENTS = SKELETON.parent_indices
_IS_ROOT = _PARENTS < 0
# The root's "parent" is itself, so its vector comes out as exactly (0, 0, 0).
_PARENTS_OR_SELF = np.where(_IS_ROOT, np.arange(N_KEYPOINTS), _PARENTS)


class Flag(enum.IntFlag):
    """Why a frame is degenerate (bit mask, stored in `poses_normalized.flags`)."""

    NON_FINITE = 1
    COINCIDENT_SHOULDERS = 2
    ZERO_LENGTH_BONE = 4
    ZERO_RANGE = 8
    LOW_VISIBILITY = 16
    # The pose stage found the 3D body implausible (`poses.implausible`: a bone changed length,
    # an elbow folded shut, a joint jumped; tasks/pose/plausibility.py).
    IMPLAUSIBLE = 32


# Bone length (metres) from each keypoint's parent: the avatar's proportions, at the scale of
# the data the models learn. Measured with MediaPipe world landmarks (this stage's input) on the
# astronaut and messi5 photos, left/right averaged, rounded to 1 cm; MediaPipe's people come out
# smaller than anthropometric tables (upper arm 0.23 m, not ~0.30 m).
DEFAULT_BONE_LENGTHS_BY_NAME: dict[str, float] = {
    "belly": 0.0,
    "chest": 0.26,  # torso middle -> a little above the shoulder line
    "neck": 0.09,
    "head_top": 0.19,
    "left_shoulder": 0.17,
    "left_elbow": 0.23,  # upper arm
    "left_wrist": 0.21,  # forearm
    "right_shoulder": 0.17,
    "right_elbow": 0.23,
    "right_wrist": 0.21,
    "left_hip": 0.27,
    "right_hip": 0.27,
}
DEFAULT_BONE_LENGTHS = np.array(
    [DEFAULT_BONE_LENGTHS_BY_NAME[n] for n in SKELETON.names], dtype=np.float64
)

# Keypoints that carry the gesture: a frame where one of them is barely seen is flagged. Hips and
# belly are left out on purpose: seated hosts behind desks hide them (docs/design.md).
GESTURE_KEYPOINTS = (
    "head_top", "neck", "chest",
    "left_shoulder", "left_elbow", "left_wrist",
    "right_shoulder", "right_elbow", "right_wrist",
)


# ---------------------------------------------------------------------------------------------
# Global statistics


@dataclass(frozen=True)
class GlobalStats:
    """Per-axis (x, y, z) minimum and maximum over the training split (paper IV-E)."""

    k_min: tuple[float, float, float]
    k_max: tuple[float, float, float]

    def __post_init__(self) -> None:
        k_min = tuple(float(v) for v in self.k_min)
        k_max = tuple(float(v) for v in self.k_max)
        if len(k_min) != 3 or len(k_max) != 3:
            raise ConfigError(f"global stats need 3 axes, got k_min={k_min}, k_max={k_max}")
        if not np.isfinite(k_min + k_max).all() or not all(
            hi > lo for lo, hi in zip(k_min, k_max, strict=True)
        ):
            raise ConfigError(
                f"global stats need finite k_max > k_min on every axis, got k_min={k_min}, "
                f"k_max={k_max}: recompute them from non-degenerate training frames"
            )
        object.__setattr__(self, "k_min", k_min)
        object.__setattr__(self, "k_max", k_max)

    def min_array(self, dtype: np.dtype | type = np.float64) -> np.ndarray:
        return np.array(self.k_min, dtype=dtype)

    def scale_array(self, dtype: np.dtype | type = np.float64) -> np.ndarray:
        """K_max - K_min per axis (the paper's K_scale is its reciprocal)."""
        return (np.array(self.k_max) - np.array(self.k_min)).astype(dtype)


def _bounds(K: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Per-axis (min, max) over the kept frames of K (N, 12, 3), None when none is kept."""
    if not keep.any():
        return None
    points = K[keep]
    return points.min(axis=(0, 1)).astype(np.float64), points.max(axis=(0, 1)).astype(np.float64)


def _stats_from_bounds(lo: np.ndarray, hi: np.ndarray) -> GlobalStats:
    # Rounded outward to float32, the storage type of `normalization_stats`, so the stored stats
    # still enclose every training value and training frames stay in [0, 1].
    lo32, hi32 = lo.astype(np.float32), hi.astype(np.float32)
    lo32 = np.where(lo32 > lo, np.nextafter(lo32, np.float32(-np.inf)), lo32)
    hi32 = np.where(hi32 < hi, np.nextafter(hi32, np.float32(np.inf)), hi32)
    try:
        return GlobalStats(tuple(lo32.tolist()), tuple(hi32.tolist()))
    except ConfigError:
        raise InputError(
            f"training frames are flat on some axis (min {lo.tolist()}, max {hi.tolist()}): "
            "global normalisation needs a spread on x, y and z"
        ) from None


def compute_global_stats(K_train: np.ndarray, valid: np.ndarray | None = None) -> GlobalStats:
    """Per-axis min/max over the rotated training frames (..., 12, 3) that are finite and valid."""
    K_train = _check_keypoints(K_train, "K_train").reshape(-1, N_KEYPOINTS, 3)
    keep = _finite_frames(K_train, frame_axis=0)
    if valid is not None:
        keep &= np.asarray(valid, dtype=bool).reshape(-1)
    bounds = _bounds(K_train, keep)
    if bounds is None:
        raise InputError(
            f"no usable training frame among {len(K_train)}: global normalisation needs at "
            "least one finite, valid frame from the training split"
        )
    return _stats_from_bounds(*bounds)


# ---------------------------------------------------------------------------------------------
# Kernels on one block transposed to (12, 3, b); `finite` is (b,). Each returns the block and
# its flags (frames that are not finite get no flags from the kernel: NON_FINITE says it all).


def _check_keypoints(K: np.ndarray, what: str = "K") -> np.ndarray:
    K = np.asarray(K)
    if K.dtype not in (np.float32, np.float64):
        K = K.astype(np.float64)
    if K.ndim < 2 or K.shape[-2:] != (N_KEYPOINTS, 3):
        raise InputError(
            f"{what} must have shape (..., {N_KEYPOINTS}, 3) in SKELETON order, got {K.shape}"
        )
    return K


def _finite_frames(frames: np.ndarray, frame_axis: int) -> np.ndarray:
    """True per frame (along `frame_axis` of a 3-D array) where every coordinate is finite."""
    axes = tuple(a for a in range(frames.ndim) if a != frame_axis)
    # A NaN/inf anywhere makes the frame's sum non-finite: one reduction, ~10x cheaper than
    # isfinite().all(); only the suspicious frames are checked exactly (huge finite values can
    # overflow the sum).
    with np.errstate(over="ignore", invalid="ignore"):
        finite = np.isfinite(frames.sum(axis=axes))
    if not finite.all():
        suspicious = np.flatnonzero(~finite)
        picked = np.take(frames, suspicious, axis=frame_axis)
        finite[suspicious] = np.isfinite(picked).all(axis=axes)
    return finite


def _flag(condition: np.ndarray, flag: Flag) -> np.ndarray:
    return np.where(condition, np.int32(flag), np.int32(0))


def _zero_frames(block: np.ndarray, finite: np.ndarray) -> np.ndarray:
    if not finite.all():
        block[..., ~finite] = 0.0
    return block


def _rotate_block(kt: np.ndarray, finite: np.ndarray, eps: float):
    d = kt[_LEFT_SHOULDER, :2] - kt[_RIGHT_SHOULDER, :2]  # (2, b)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.hypot(d[0], d[1])
        coincident = finite & ~(r > eps)
        ok = finite & ~coincident
        r = np.where(ok, r, 1.0)
        # R_z(theta), theta = -atan2(dy, dx): cos = dx / r, sin = -dy / r; no trig needed.
        c = np.where(ok, d[0] / r, 1.0).astype(kt.dtype)
        s = np.where(ok, -d[1] / r, 0.0).astype(kt.dtype)
    theta = np.arctan2(s, c)
    x, y = kt[:, 0], kt[:, 1]  # (12, b)
    out = np.empty_like(kt)
    out[:, 0] = c * x - s * y
    out[:, 1] = s * x + c * y
    out[:, 2] = kt[:, 2]
    return _zero_frames(out, finite), _flag(coincident, Flag.COINCIDENT_SHOULDERS), theta


def _individual_block(kt: np.ndarray, finite: np.ndarray, eps: float):
    lo = kt.min(axis=0)  # (3, b)
    extent = kt.max(axis=0) - lo
    with np.errstate(invalid="ignore"):
        flat = ~(extent > eps)
        # Division, not multiplication by 1/extent: fl(k - min) <= fl(max - min) keeps the
        # result <= 1 exactly (a reciprocal can overshoot by one ulp).
        out = (kt - lo) / np.where(flat, 1.0, extent).astype(kt.dtype)
    out[:, flat] = 0.0
    return _zero_frames(out, finite), _flag(flat.any(axis=0) & finite, Flag.ZERO_RANGE)


def _global_block(kt: np.ndarray, finite: np.ndarray, stats: GlobalStats):
    lo = stats.min_array(kt.dtype)[:, None]  # (3, 1)
    scale = stats.scale_array(kt.dtype)[:, None]
    with np.errstate(invalid="ignore"):
        out = (kt - lo) / scale
    return _zero_frames(out, finite), np.zeros(kt.shape[-1], dtype=np.int32)


def _norm3(V: np.ndarray) -> np.ndarray:
    """Length along axis 1 of (12, 3, b) -> (12, b)."""
    return np.sqrt(V[:, 0] * V[:, 0] + V[:, 1] * V[:, 1] + V[:, 2] * V[:, 2])


def _vector_block(kt: np.ndarray, finite: np.ndarray, eps: float):
    V = kt - kt[_PARENTS_OR_SELF]  # (12, 3, b)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = _norm3(V)  # (12, b)
        long_enough = n > eps
        inv = np.where(long_enough, 1.0 / n, 0.0).astype(kt.dtype)  # short bones -> (0, 0, 0)
    V *= inv[:, None, :]
    short = ~long_enough
    short[_IS_ROOT] = False
    return _zero_frames(V, finite), _flag(short.any(axis=0) & finite, Flag.ZERO_LENGTH_BONE)


Kernel = Callable[[np.ndarray, np.ndarray], tuple]


def _run(K: np.ndarray, kernels: tuple[Kernel, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Apply kernels in order, block by block: (features, theta or zeros, flags)."""
    K = _check_keypoints(K)
    lead = K.shape[:-2]
    frames = K.reshape(-1, N_KEYPOINTS, 3)
    out = np.empty_like(frames)
    theta = np.zeros(len(frames), dtype=K.dtype)
    flags = np.zeros(len(frames), dtype=np.int32)
    for start in range(0, len(frames), CHUNK_FRAMES):
        block = slice(start, start + CHUNK_FRAMES)
        kt = np.ascontiguousarray(frames[block].transpose(1, 2, 0))  # (12, 3, b)
        finite = _finite_frames(kt, frame_axis=2)
        block_flags = _flag(~finite, Flag.NON_FINITE)
        for kernel in kernels:
            kt, kernel_flags, *rest = kernel(kt, finite)
            block_flags |= kernel_flags
            if rest:
                theta[block] = rest[0]
        out[block] = kt.transpose(2, 0, 1)
        flags[block] = block_flags
    return out.reshape(K.shape), theta.reshape(lead), flags.reshape(lead)


def _method_kernel(method: Method, stats: GlobalStats | None, eps: float) -> Kernel:
    if method == INDIVIDUAL:
        return lambda kt, finite: _individual_block(kt, finite, eps)
    if method == GLOBAL:
        if stats is None:
            raise ConfigError("global normalisation needs the training split's GlobalStats")
        return lambda kt, finite: _global_block(kt, finite, stats)
    if method == VECTOR:
        return lambda kt, finite: _vector_block(kt, finite, eps)
    raise ConfigError(f"unknown normalisation method {method!r}; known: {METHODS}")


# ---------------------------------------------------------------------------------------------
# Public pure functions


def rotate(K: np.ndarray, eps: float = EPS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Paper eq. 1-2: (K_rot (..., 12, 3), theta (...) radians, flags (...) int32)."""
    return _run(K, (lambda kt, finite: _rotate_block(kt, finite, eps),))


def unrotate(K_rot: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Undo `rotate`: R_z(-theta) K_rot."""
    K_rot = _check_keypoints(K_rot, "K_rot")
    c = np.cos(theta).astype(K_rot.dtype)[..., None]
    s = np.sin(theta).astype(K_rot.dtype)[..., None]
    x, y = K_rot[..., 0], K_rot[..., 1]
    out = np.empty_like(K_rot)
    out[..., 0] = c * x + s * y
    out[..., 1] = -s * x + c * y
    out[..., 2] = K_rot[..., 2]
    return out


def normalize_individual(K: np.ndarray, eps: float = EPS) -> tuple[np.ndarray, np.ndarray]:
    """Paper eq. 3: per frame and axis (k - min) / (max - min) over the 12 keypoints, in [0, 1]."""
    features, _, flags = _run(K, (_method_kernel("individual", None, eps),))
    return features, flags


def normalize_global(K: np.ndarray, stats: GlobalStats) -> tuple[np.ndarray, np.ndarray]:
    """(K - K_min) / (K_max - K_min) with the training split's stats; off-train may leave [0, 1]."""
    features, _, flags = _run(K, (_method_kernel("global", stats, EPS),))
    return features, flags


def denormalize_global(Kn: np.ndarray, stats: GlobalStats) -> np.ndarray:
    """Inverse of `normalize_global`: Kn * (K_max - K_min) + K_min."""
    Kn = _check_keypoints(Kn, "Kn")
    return Kn * stats.scale_array(Kn.dtype) + stats.min_array(Kn.dtype)


def normalize_vector(K: np.ndarray, eps: float = EPS) -> tuple[np.ndarray, np.ndarray]:
    """Unit vector from each keypoint's parent (SKELETON.parents); belly = (0, 0, 0)."""
    features, _, flags = _run(K, (_method_kernel("vector", None, eps),))
    return features, flags


def bone_lengths(K: np.ndarray) -> np.ndarray:
    """(..., 12) distance from each keypoint to its parent; 0 for the root (belly)."""
    K = _check_keypoints(K)
    V = K - np.take(K, _PARENTS_OR_SELF, axis=-2)
    return np.sqrt((V * V).sum(axis=-1))


def vectors_to_coordinates(V: np.ndarray, lengths: np.ndarray | None = None) -> np.ndarray:
    """Inverse of `normalize_vector`: coordinates with the belly at the origin.

    `lengths` is (12,) (`DEFAULT_BONE_LENGTHS`, the avatar's, when None) or (..., 12) measured
    per person or frame with `bone_lengths`. Vectors are rescaled to unit length first, because
    model outputs are only approximately unit; a zero vector puts the keypoint on its parent.
    """
    V = _check_keypoints(V, "V")
    lengths = DEFAULT_BONE_LENGTHS if lengths is None else np.asarray(lengths, dtype=np.float64)
    if lengths.shape[-1:] != (N_KEYPOINTS,):
        raise InputError(f"bone lengths must have shape (12,) or (..., 12), got {lengths.shape}")
    n = np.sqrt((V * V).sum(axis=-1))  # (..., 12)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(n > 0, lengths / n, 0.0)
    steps = V * scale[..., None].astype(V.dtype)
    K = np.zeros(np.broadcast_shapes(V.shape, (*lengths.shape, 3)), dtype=steps.dtype)
    for child, parent in enumerate(_PARENTS):
        if parent >= 0:  # parents come first in SKELETON order: one forward pass suffices
            K[..., child, :] = K[..., parent, :] + steps[..., child, :]
    return K


def visibility_flags(
    visibility: np.ndarray,
    min_visibility: float,
    keypoints: tuple[str, ...] = GESTURE_KEYPOINTS,
) -> np.ndarray:
    """(..., 12) visibility -> int32 LOW_VISIBILITY where a listed keypoint is below threshold."""
    visibility = np.asarray(visibility)
    if visibility.shape[-1:] != (N_KEYPOINTS,):
        raise InputError(f"visibility must have shape (..., 12), got {visibility.shape}")
    columns = [SKELETON.index(name) for name in keypoints]
    with np.errstate(invalid="ignore"):
        low = ~(visibility[..., columns] >= min_visibility).all(axis=-1)
    return _flag(low, Flag.LOW_VISIBILITY)


@dataclass(frozen=True)
class NormalizeConfig:
    """When a frame counts as degenerate (the three methods themselves have no parameters)."""

    # Below this visibility a gesture keypoint is a guess; 0.5 is MediaPipe's own default
    # threshold for drawing a landmark.
    min_visibility: float = 0.5
    visibility_keypoints: tuple[str, ...] = GESTURE_KEYPOINTS
    eps: float = EPS

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_visibility <= 1.0:
            raise ConfigError(f"min_visibility must lie in [0, 1], got {self.min_visibility}")
        if not self.eps > 0:
            raise ConfigError(f"eps must be > 0, got {self.eps}")
        for name in self.visibility_keypoints:
            SKELETON.index(name)  # KeyError naming the known keypoints


@dataclass(frozen=True)
class Normalized:
    """One method's output: features (..., 12, 3), theta (...), flags (...)."""

    features: np.ndarray
    theta: np.ndarray
    flags: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return self.flags == 0


def normalize_frames(
    K: np.ndarray,
    method: Method,
    stats: GlobalStats | None = None,
    visibility: np.ndarray | None = None,
    config: NormalizeConfig = NormalizeConfig(),
) -> Normalized:
    """Rotate (eq. 1-2), then normalise with `method`, in one pass; flags gather every reason."""
    eps = config.eps
    kernels = (
        lambda kt, finite: _rotate_block(kt, finite, eps),
        _method_kernel(method, stats, eps),
    )
    features, theta, flags = _run(K, kernels)
    if visibility is not None:
        flags |= visibility_flags(visibility, config.min_visibility, config.visibility_keypoints)
    return Normalized(features, theta, flags)


# ---------------------------------------------------------------------------------------------
# The stage: poses -> normalization_stats (training split) + poses_normalized (three methods)

DEFAULT_SPLIT = SplitConfig()
_CARRIED = ("clip_id", "frame", "time_s", "role", "speaking")  # poses columns copied through


@dataclass(frozen=True)
class NormalizeResult:
    """What `normalize_poses` wrote for one show."""

    show: str
    stats_id: str
    stats: GlobalStats
    train_videos: tuple[str, ...]
    videos: tuple[str, ...]
    rows_per_method: int
    invalid_frames: int  # frames with flags != 0 in the vector method
    written: tuple[io.WriteResult, ...] = ()  # every partition replaced (the cache's outputs)


def _poses_frames(settings: Settings, show: str, video_id: str) -> pl.DataFrame:
    return io.read("poses", settings, show=show, video_id=video_id).sort(
        "clip_id", "role", "frame"
    )


def implausible_flags(df: pl.DataFrame) -> np.ndarray:
    """(N,) Flag.IMPLAUSIBLE where the pose stage marked the row implausible, else 0."""
    if "implausible" not in df.columns:
        return np.zeros(df.height, dtype=np.int32)
    marked = df.get_column("implausible").fill_null(False).to_numpy().astype(bool)
    return np.where(marked, int(Flag.IMPLAUSIBLE), 0).astype(np.int32)


def _keypoints_of(df: pl.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """(N, 12, 3) float32 keypoints and (N, 12) visibility from poses rows."""
    K = df.get_column("keypoints_3d").to_numpy().reshape(-1, N_KEYPOINTS, 3)
    return K.astype(np.float32, copy=False), df.get_column("visibility").to_numpy()


def _training_bounds(
    settings: Settings, show: str, videos: list[str], config: NormalizeConfig
) -> tuple[GlobalStats, int]:
    """Global stats over the valid rotated frames of the training videos, read one by one."""
    lows, highs, n_frames = [], [], 0
    for video_id in videos:
        frames = _poses_frames(settings, show, video_id)
        K, vis = _keypoints_of(frames)
        K_rot, _, flags = rotate(K, config.eps)
        flags |= visibility_flags(vis, config.min_visibility, config.visibility_keypoints)
        flags |= implausible_flags(frames)
        keep = flags == 0
        bounds = _bounds(K_rot, keep)
        if bounds is not None:
            lows.append(bounds[0])
            highs.append(bounds[1])
            n_frames += int(keep.sum())
    if not lows:
        raise InputError(
            f"show {show!r}: no valid frame in the training videos {videos}; global "
            "normalisation needs at least one (check the pose stage's output and visibility)"
        )
    return _stats_from_bounds(np.min(lows, axis=0), np.max(highs, axis=0)), n_frames


def _stats_id(show: str, videos: list[str], stats: GlobalStats, n_frames: int,
              config: NormalizeConfig, split: SplitConfig) -> str:
    """Content id of the stats: the training videos, the bounds themselves, config and code.

    Built from what the statistics are, not from the files they were read from, so a `poses`
    partition rewritten with the same content (the rebuild of a deleted output) keeps the id.
    """
    payload = {
        "show": show,
        "videos": videos,
        "k_min": np.asarray(stats.k_min, dtype=np.float64).tolist(),
        "k_max": np.asarray(stats.k_max, dtype=np.float64).tolist(),
        "n_frames": int(n_frames),
        "config": asdict(config),
        "split": asdict(split),
        "code": code_version(__name__),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]


def normalized_rows(
    poses: pl.DataFrame, method: Method, stats: GlobalStats, stats_id: str,
    config: NormalizeConfig,
) -> pl.DataFrame:
    """poses rows of one video -> poses_normalized rows for one method (partition columns out)."""
    K, vis = _keypoints_of(poses)
    result = normalize_frames(K, method, stats if method == GLOBAL else None, vis, config)
    flags = result.flags | implausible_flags(poses)
    return poses.select(_CARRIED).with_columns(
        pl.Series("features", result.features.reshape(-1, FRAME_DIM)),
        pl.Series("theta", result.theta.astype(np.float32)),
        pl.Series("valid", flags == 0),
        pl.Series("flags", flags),
        pl.lit(stats_id if method == GLOBAL else None, dtype=pl.String).alias("stats_id"),
    )


def normalize_show(
    show: str, settings: Settings, config: NormalizeConfig = NormalizeConfig(),
    split: SplitConfig = DEFAULT_SPLIT,
) -> NormalizeResult:
    """Compute the training stats, write `normalization_stats` and every video's three methods."""
    videos = sorted(
        io.scan("poses", settings).filter(pl.col("show") == show)
        .select("video_id").unique().collect().get_column("video_id").to_list()
    )
    if not videos:
        raise InputError(f"show {show!r} has no rows in table poses: run the pose stage first")
    train = [v for v in videos if split_of(v, split) == TRAIN]
    if not train:
        raise InputError(
            f"show {show!r}: none of its {len(videos)} videos falls in the training split, so "
            "global normalisation has no statistics; add videos or change SplitConfig"
        )
    stats, n_frames = _training_bounds(settings, show, train, config)
    stats_id = _stats_id(show, train, stats, n_frames, config, split)
    written = [io.write_partition("normalization_stats", [{
        "stats_id": stats_id, "split": "train", "k_min": list(stats.k_min),
        "k_max": list(stats.k_max), "n_frames": n_frames, "n_videos": len(train),
        "created_at": dt.datetime.now(dt.UTC),
    }], settings, show=show)]

    rows = invalid = 0
    for video_id in tqdm(videos, desc=f"normalize {show}", unit="video", disable=None):
        poses = _poses_frames(settings, show, video_id)
        for method in METHODS:
            out = normalized_rows(poses, method, stats, stats_id, config)
            written.append(io.write_partition("poses_normalized", out, settings, method=method,
                                              show=show, video_id=video_id))
            if method == VECTOR:
                invalid += int((~out.get_column("valid")).sum())
        rows += poses.height
    _drop_stale_videos(settings, show, set(videos))
    return NormalizeResult(show, stats_id, stats, tuple(train), tuple(videos), rows, invalid,
                           tuple(written))


def _drop_stale_videos(settings: Settings, show: str, videos: set[str]) -> None:
    """Remove poses_normalized partitions of videos that no longer have poses."""
    stale = set(
        io.scan("poses_normalized", settings).filter(pl.col("show") == show)
        .select("video_id").unique().collect().get_column("video_id").to_list()
    ) - videos
    for video_id in sorted(stale):
        io.delete_where("poses_normalized", settings, show=show, video_id=video_id)
        log.info("show %s: removed poses_normalized of withdrawn video %s", show, video_id)


def remove_normalized(show: str, video_id: str, settings: Settings) -> int:
    """Remove a withdrawn video's normalised frames, every method at once; rows removed."""
    return io.delete_where("poses_normalized", settings, show=show, video_id=video_id)


@task(name="normalize_poses", retry_condition_fn=transient_only,
      retries=2, retry_delay_seconds=[1, 10],
      **stage_cache(tables={"poses": ("show",)}))
def normalize_poses(
    show: str, settings: Settings, config: NormalizeConfig = NormalizeConfig(),
    split: SplitConfig = DEFAULT_SPLIT,
) -> NormalizeResult:
    """Stage: rotate + normalise a show's poses (three methods) with training-split stats."""
    result = normalize_show(show, settings, config, split)
    get_run_logger().info(
        "show %s: %d frames x %d methods over %d videos (%d training); stats %s k_min=%s "
        "k_max=%s; %d invalid frames", show, result.rows_per_method, len(METHODS),
        len(result.videos), len(result.train_videos), result.stats_id, result.stats.k_min,
        result.stats.k_max, result.invalid_frames,
    )
    return result
