"""video_poses: the pose stage's verdict on every video it ran on, clips or none (paper IV-B).

Written only by the pose stage (`estimate_poses`, and the Synth Show's ground-truth mode through
the same writer): one row per video, so a video that yields no training data says why: the
speaker stage found no speech turn, none of its turns was kept, it is too short for one step of
the models, or its media could not be decoded. Per-clip verdicts are in `clip_poses`.
"""

import polars as pl
import pyarrow as pa

from storage_schemas.table import NO_UNIT, Column, TableSpec, rule

# What the pose stage made of a video (first that applies, in this order).
UNREADABLE = "unreadable"  # the media file cannot be opened or decoded
TOO_SHORT = "too short"  # fewer frames than one step of the models
NO_SPEECH = "no speech"  # the speaker stage found no turn at all (no clips)
NO_CANDIDATE = "no candidate clip"  # every turn was dropped by the speaker stage
JUDGED = "clips judged"  # its candidate clips were judged (see clip_poses)
VIDEO_VERDICTS: tuple[str, ...] = (UNREADABLE, TOO_SHORT, NO_SPEECH, NO_CANDIDATE, JUDGED)

TABLE = TableSpec(
    name="video_poses",
    doc="The pose stage's verdict per video: its clips judged, or why there was nothing to judge.",
    columns=(
        Column("show", pa.string(), doc="show name (manifest `name`)", unit=NO_UNIT),
        Column("video_id", pa.string(), doc="the judged video (videos.video_id)", unit=NO_UNIT),
        Column("verdict", pa.string(), choices=VIDEO_VERDICTS,
               doc="clips judged | unreadable | too short | no speech | no candidate clip",
               unit=NO_UNIT),
        Column("detail", pa.string(), nullable=True,
               doc="what was seen, in words (the decode error, the duration, the drop reasons)",
               unit=NO_UNIT),
        Column("n_frames", pa.int32(), bounds=(0, None),
               doc="25 fps frames of the video (0 when unreadable)", unit="frames"),
        Column("clips_judged", pa.int32(), bounds=(0, None),
               doc="rows this video has in clip_poses", unit="count"),
        Column("clips_kept", pa.int32(), bounds=(0, None),
               doc="of those, clips kept (clip_poses.kept)", unit="count"),
        Column("frames_written", pa.int32(), bounds=(0, None),
               doc="frames with both people written to `poses`", unit="frames"),
    ),
    primary_key=("video_id",),
    partition_by=("show", "video_id"),
    extra_invariants=(
        rule("kept_within_judged", "clips_kept must not exceed clips_judged",
             pl.col("clips_kept") <= pl.col("clips_judged"), ("clips_kept", "clips_judged")),
        rule("reason_has_detail", "a video without judged clips must say why in `detail`",
             (pl.col("verdict") == JUDGED) | pl.col("detail").is_not_null(),
             ("verdict", "detail")),
    ),
)
