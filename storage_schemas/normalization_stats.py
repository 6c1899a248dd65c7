"""normalization_stats: global min/max over the TRAINING split (paper IV-E, computed artifact)."""

import polars as pl
import pyarrow as pa

from storage_schemas.table import Column, TableSpec, keypoints, rule

TABLE = TableSpec(
    name="normalization_stats",
    doc="K_min and K_max of global normalisation, computed over the training split only.",
    columns=(
        Column("stats_id", pa.string(), doc="content fingerprint of the inputs"),
        Column("show", pa.string()),
        Column("split", pa.string(), choices=("train",)),
        Column("k_min", keypoints(3), doc="(x, y, z) minima over all keypoints and frames"),
        Column("k_max", keypoints(3)),
        Column("n_frames", pa.int64(), bounds=(1, None)),
        Column("n_videos", pa.int32(), bounds=(1, None)),
        Column("created_at", pa.timestamp("us", tz="UTC")),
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
