"""poses_normalized: rotated + normalised keypoints (paper IV-D/E), one row per method."""

import pyarrow as pa

from storage_schemas.core.skeleton import FRAME_DIM
from storage_schemas.core.vocab import METHODS
from storage_schemas.poses import PERSON_FRAME
from storage_schemas.table import NO_UNIT, Column, TableSpec, increasing, keypoints

TABLE = TableSpec(
    name="poses_normalized",
    doc="36-D features per frame and person for each normalisation method; `valid` + `flags`.",
    columns=(
        Column("method", pa.string(), choices=METHODS,
               doc="normalisation (paper IV-E): individual | global | vector", unit=NO_UNIT),
        *PERSON_FRAME,
        Column("speaking", pa.bool_(), doc="this person is the clip's speaker", unit=NO_UNIT),
        Column("features", keypoints(FRAME_DIM),
               doc="(12, 3) row-major in SKELETON order, flattened: individual/global scaled "
                   "per axis into [0, 1] (global: val/test may leave it), vector: unit vector "
                   "from the parent keypoint (belly 0); by name in `pose_features`",
               unit="dimensionless"),
        Column("theta", pa.float32(), doc="rotation angle about z applied (paper eq. 1)",
               unit="rad"),
        Column("valid", pa.bool_(), doc="false when the frame is degenerate (see flags)",
               unit=NO_UNIT),
        Column("flags", pa.int32(),
               doc="bit mask of degeneracy reasons (tasks.gesture.normalize.Flag: 1 NON_FINITE, "
                   "2 COINCIDENT_SHOULDERS, 4 ZERO_LENGTH_BONE, 8 ZERO_RANGE, 16 LOW_VISIBILITY)",
               unit="bit mask"),
        Column("stats_id", pa.string(), nullable=True,
               doc="normalization_stats row used (global method; null otherwise)", unit=NO_UNIT),
    ),
    primary_key=("method", "clip_id", "role", "frame"),
    partition_by=("method", "show", "video_id"),
    extra_invariants=(increasing("frame", within=("clip_id", "role")),),
)
