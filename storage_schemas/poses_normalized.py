"""poses_normalized: rotated + normalised keypoints (paper IV-D/E), one row per method."""

import pyarrow as pa

from storage_schemas.core.skeleton import FRAME_DIM
from storage_schemas.core.vocab import METHODS, ROLES
from storage_schemas.table import Column, TableSpec, increasing, keypoints

TABLE = TableSpec(
    name="poses_normalized",
    doc="36-D features per frame and person for each normalisation method; `valid` + `flags`.",
    columns=(
        Column("method", pa.string(), choices=METHODS),
        Column("show", pa.string()),
        Column("video_id", pa.string()),
        Column("clip_id", pa.string()),
        Column("frame", pa.int32(), bounds=(0, None)),
        Column("time_s", pa.float64(), bounds=(0, None)),
        Column("role", pa.string(), choices=ROLES),
        Column("speaking", pa.bool_()),
        Column("features", keypoints(FRAME_DIM), doc="(12, 3) row-major, flattened"),
        Column("theta", pa.float32(), doc="rotation angle about z (rad), paper eq. 1"),
        Column("valid", pa.bool_(), doc="false when the frame is degenerate (see flags)"),
        Column("flags", pa.int32(),
               doc="bit mask of degeneracy reasons (tasks.gesture.normalize.Flag)"),
        Column("stats_id", pa.string(), nullable=True, doc="normalization_stats row (global)"),
    ),
    primary_key=("method", "clip_id", "role", "frame"),
    partition_by=("method", "show", "video_id"),
    extra_invariants=(increasing("frame", within=("clip_id", "role")),),
)
