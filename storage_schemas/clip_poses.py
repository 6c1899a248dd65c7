"""clip_poses: the pose stage's verdict on every clip it judged (paper IV-B/IV-C).

Written only by the pose stage (`estimate_poses`, and the Synth Show's ground-truth mode through
the same writer): one row per clip the speaker stage kept. `clips` is never rewritten; the view
`clip_status` (storage_schemas/views.py) joins the two.
"""

import polars as pl
import pyarrow as pa

from storage_schemas.table import NO_UNIT, Column, TableSpec, rule

TABLE = TableSpec(
    name="clip_poses",
    doc="The pose stage's verdict per judged clip: kept or the first broken filter rule.",
    columns=(
        Column("show", pa.string(), doc="show name (manifest `name`)", unit=NO_UNIT),
        Column("video_id", pa.string(), doc="the clip's video (videos.video_id)", unit=NO_UNIT),
        Column("clip_id", pa.string(), doc="the judged clip (clips.clip_id)", unit=NO_UNIT),
        Column("kept", pa.bool_(), doc="both people usable: the clip's frames are in `poses`",
               unit=NO_UNIT),
        Column("drop_reason", pa.string(), nullable=True,
               doc="the first pose filter the clip broke (tasks/pose/filters.py)", unit=NO_UNIT),
        Column("n_frames", pa.int32(), bounds=(0, None),
               doc="frames with both people written to `poses` (0 when dropped)", unit="frames"),
        Column("two_person_fraction", pa.float32(), bounds=(0, 1),
               doc="fraction of the clip's frames where both people were tracked (frames of "
                   "shots too short to use left out)", unit="0-1"),
        Column("n_shots", pa.int32(), bounds=(0, None),
               doc="camera shots of the clip long enough to use (tasks/pose/shots.py)",
               unit="shots"),
        Column("short_shot_frames", pa.int32(), bounds=(0, None),
               doc="frames in pieces between camera cuts too short to use (not written)",
               unit="frames"),
        Column("layout", pa.string(), nullable=True,
               doc="the layouts of the clip's usable shots in order of first appearance, joined "
                   "by '+': two-shot | split screen | picture-in-picture | close-up "
                   "(tasks/pose/layout.py); null when no shot was looked at (unreadable, too "
                   "short)", unit=NO_UNIT),
        Column("closeup_frames", pa.int32(), bounds=(0, None),
               doc="frames in close-up shots of one person (left out: not judged, not written)",
               unit="frames"),
    ),
    primary_key=("clip_id",),
    partition_by=("show", "video_id"),
    extra_invariants=(
        rule("dropped_has_reason", "a clip with kept=false must have a drop_reason",
             pl.col("kept") | pl.col("drop_reason").is_not_null(), ("kept", "drop_reason")),
    ),
)
