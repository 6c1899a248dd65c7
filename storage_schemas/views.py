"""Views: facts derived at read time from the tables that own them (never written back).

`clip_status` is what a clip is, all stages together: the speaker stage's turn and verdict
(`clips`), whether it has words (`words`: at least one word assigned to it), and the pose
stage's verdict (`clip_poses`). A clip is `usable` for training when both stages kept it.
Every view is also a table name in `gesturebot query`:

    gesturebot query "select video_id, count(*) from clip_status where usable group by 1"
"""

from __future__ import annotations

from collections.abc import Callable

import polars as pl

from storage_schemas import get_table, io
from storage_schemas.core.settings import Settings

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


VIEWS: dict[str, Callable[[Settings], pl.LazyFrame]] = {"clip_status": clip_status}
