"""Views: facts derived at read time from the tables that own them (never written back).

`clip_status` is what a clip is, all stages together: the speaker stage's turn and verdict
(`clips`), whether it has words (`words`: at least one word assigned to it), and the pose
stage's verdict (`clip_poses`). A clip is `usable` for training when both stages kept it.

`pose_keypoints` and `pose_features` are `poses` and `poses_normalized` with every keypoint
by name (`right_wrist_x`, ...), in the skeleton's order (paper IV-C), so SQL never indexes
into the packed arrays by number. Every view is also a table name in `gesturebot query`:

    gesturebot query "select video_id, count(*) from clip_status where usable group by 1"
    gesturebot query "select frame, right_wrist_z from pose_keypoints where role = 'host'"

Every column of a view is declared (`VIEW_SPECS`) with its meaning and unit, like a table's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import polars as pl
import pyarrow as pa

from storage_schemas import get_table, io
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import SKELETON
from storage_schemas.table import NO_UNIT, Column

CLIP_STATUS_COLUMNS = (
    "has_words", "n_words", "pose_kept", "pose_drop_reason", "n_frames", "two_person_fraction",
    "usable",
)


def clip_status(settings: Settings) -> pl.LazyFrame:
    """`clips` + has_words / n_words + the pose verdict + usable (kept by both stages).

    pose_kept is null while the pose stage has not judged the clip (dropped upstream, or not
    run yet); such a clip is not usable.
    """
    words = (io.scan("words", settings).group_by("clip_id")
             .agg(pl.len().cast(pl.Int32).alias("n_words")))
    poses = io.scan("clip_poses", settings).select(
        "clip_id", pl.col("kept").alias("pose_kept"),
        pl.col("drop_reason").alias("pose_drop_reason"), "n_frames", "two_person_fraction")
    return (
        io.scan("clips", settings)
        .join(words, on="clip_id", how="left")
        .join(poses, on="clip_id", how="left")
        .with_columns(
            pl.col("n_words").fill_null(0),
            (pl.col("n_words").fill_null(0) > 0).alias("has_words"),
            (pl.col("kept") & pl.col("pose_kept").fill_null(False)).alias("usable"),
        )
        .select([*get_table("clips").column_names, *CLIP_STATUS_COLUMNS])
    )


# Columns a keypoint expands to: (suffix, packed column, coordinate, dims per keypoint, unit).
_POSE_PARTS = (
    ("x", "keypoints_3d", 0, 3, "m", "x in the paper's frame (3D)"),
    ("y", "keypoints_3d", 1, 3, "m", "y in the paper's frame (3D)"),
    ("z", "keypoints_3d", 2, 3, "m", "z in the paper's frame (3D, up)"),
    ("u", "keypoints_2d", 0, 2, "image fraction", "image x / width (2D)"),
    ("v", "keypoints_2d", 1, 2, "image fraction", "image y / height (2D)"),
    ("visibility", "visibility", 0, 1, "0-1", "visibility"),
)
_FEATURE_PARTS = (
    ("x", "features", 0, 3, "dimensionless", "normalised x (method: see `method`)"),
    ("y", "features", 1, 3, "dimensionless", "normalised y (method: see `method`)"),
    ("z", "features", 2, 3, "dimensionless", "normalised z (method: see `method`)"),
)
_POSE_KEEP = ("show", "video_id", "clip_id", "frame", "time_s", "role", "track_id", "shot",
              "panel", "speaking", "swap_repaired", "implausible", "source")
_FEATURE_KEEP = ("method", "show", "video_id", "clip_id", "frame", "time_s", "role", "speaking",
                 "theta", "valid", "flags", "stats_id")


def _named(parts: tuple[tuple[str, str, int, int, str, str], ...]) -> list[tuple[str, pl.Expr]]:
    return [(f"{name}_{suffix}",
             pl.col(packed).arr.get(SKELETON.index(name) * dims + offset))
            for name in SKELETON.names
            for suffix, packed, offset, dims, _, _ in parts]


def _named_columns(parts: tuple[tuple[str, str, int, int, str, str], ...]) -> tuple[Column, ...]:
    return tuple(Column(f"{name}_{suffix}", pa.float32(), doc=f"{name}: {what}", unit=unit)
                 for name in SKELETON.names
                 for suffix, _, _, _, unit, what in parts)


def pose_keypoints(settings: Settings) -> pl.LazyFrame:
    """`poses` with each keypoint's 3D x/y/z (m), 2D u/v (image fraction) and visibility by name."""
    return io.scan("poses", settings).select(
        *_POSE_KEEP, *(expr.alias(name) for name, expr in _named(_POSE_PARTS)))


def pose_features(settings: Settings) -> pl.LazyFrame:
    """`poses_normalized` with each keypoint's normalised x/y/z by name."""
    return io.scan("poses_normalized", settings).select(
        *_FEATURE_KEEP, *(expr.alias(name) for name, expr in _named(_FEATURE_PARTS)))


@dataclass(frozen=True)
class ViewSpec:
    """A declared view: what a row is, how it is built, and every column it has.

    `columns` are the view's own columns in order; columns taken from a table keep that
    table's declaration (same name, doc and unit).
    """

    name: str
    doc: str
    build: Callable[[Settings], pl.LazyFrame]
    columns: tuple[Column, ...]


def _from(table: str, names: tuple[str, ...] | list[str]) -> tuple[Column, ...]:
    spec = get_table(table)
    return tuple(spec.column(n) for n in names)


def _clip_status_columns() -> tuple[Column, ...]:
    poses = get_table("clip_poses")
    return (
        *_from("clips", get_table("clips").column_names),
        Column("has_words", pa.bool_(), doc="at least one word is assigned to the clip",
               unit=NO_UNIT),
        Column("n_words", pa.int32(), doc="words assigned to the clip (0 when none)",
               unit="count"),
        Column("pose_kept", pa.bool_(), nullable=True,
               doc="the pose stage's verdict (clip_poses.kept); null: not judged",
               unit=NO_UNIT),
        Column("pose_drop_reason", pa.string(), nullable=True,
               doc=poses.column("drop_reason").doc, unit=NO_UNIT),
        Column("n_frames", pa.int32(), nullable=True, doc=poses.column("n_frames").doc,
               unit="frames"),
        Column("two_person_fraction", pa.float32(), nullable=True,
               doc=poses.column("two_person_fraction").doc, unit="0-1"),
        Column("usable", pa.bool_(), doc="kept by the speaker and the pose stage: trained on",
               unit=NO_UNIT),
    )


VIEW_SPECS: dict[str, ViewSpec] = {
    spec.name: spec for spec in (
        ViewSpec("clip_status", "Every clip with its words and both stages' verdicts: "
                 "`clips` + has_words/n_words (`words`) + the pose verdict (`clip_poses`).",
                 clip_status, _clip_status_columns()),
        ViewSpec("pose_keypoints", "`poses` with every keypoint by name: <keypoint>_x/_y/_z "
                 "(3D, m, paper frame), _u/_v (2D image fractions), _visibility.",
                 pose_keypoints,
                 (*_from("poses", _POSE_KEEP), *_named_columns(_POSE_PARTS))),
        ViewSpec("pose_features", "`poses_normalized` with every keypoint's normalised "
                 "features by name: <keypoint>_x/_y/_z.",
                 pose_features,
                 (*_from("poses_normalized", _FEATURE_KEEP), *_named_columns(_FEATURE_PARTS))),
    )
}

VIEWS: dict[str, Callable[[Settings], pl.LazyFrame]] = {
    name: spec.build for name, spec in VIEW_SPECS.items()}
