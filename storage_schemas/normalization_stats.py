"""normalization_stats: global min/max over the TRAINING split (paper IV-E, computed artifact)."""

import polars as pl
import pyarrow as pa

from storage_schemas.core.vocab import TRAIN
from storage_schemas.table import NO_UNIT, Column, TableSpec, keypoints, rule

TABLE = TableSpec(
    name="normalization_stats",
    doc="K_min and K_max of global normalisation, computed over the training split only.",
    columns=(
        Column("stats_id", pa.string(), doc="content fingerprint of the inputs", unit=NO_UNIT),
        Column("show", pa.string(), doc="show name (manifest `name`)", unit=NO_UNIT),
        Column("split", pa.string(), choices=(TRAIN,),
               doc="the split the statistics come from (always train)", unit=NO_UNIT),
        Column("k_min", keypoints(3),
               doc="(x, y, z) minima over every keypoint of the valid rotated frames",
               unit="m"),
        Column("k_max", keypoints(3),
               doc="(x, y, z) maxima over every keypoint of the valid rotated frames",
               unit="m"),
        Column("n_frames", pa.int64(), bounds=(1, None),
               doc="valid rotated person-frames the statistics cover", unit="frames"),
        Column("n_videos", pa.int32(), bounds=(1, None), doc="training videos they cover",
               unit="count"),
        Column("created_at", pa.timestamp("us", tz="UTC"), doc="when they were computed",
               unit="UTC time"),
    ),
    primary_key=("show", "stats_id"),
    partition_by=("show",),
    extra_invariants=(
        rule(
            "max_above_min",
            "k_max must exceed k_min on every axis",
            (pl.col("k_max") - pl.col("k_min")).arr.min() > 0,
            ("k_min", "k_max"),
        ),
    ),
)
