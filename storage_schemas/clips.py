"""clips: a video cut at every change of speaker (paper IV-A); kept or dropped with a reason."""

import polars as pl
import pyarrow as pa

from storage_schemas.core.vocab import SPEAKERS
from storage_schemas.table import NO_UNIT, Column, TableSpec, rule

SOURCES = ("estimated", "ground_truth")

TABLE = TableSpec(
    name="clips",
    doc=("Speaker turns: who speaks from start_s to end_s, kept or dropped by the speaker stage. "
         "Written only by segment_speakers; `clip_status` (storage_schemas/views.py) joins the "
         "pose verdict and has_words."),
    columns=(
        Column("show", pa.string(), doc="show name (manifest `name`)", unit=NO_UNIT),
        Column("video_id", pa.string(), doc="the clip's video (videos.video_id)", unit=NO_UNIT),
        Column("clip_id", pa.string(), doc="<video_id>-c<NNNN>, unique across the data root",
               unit=NO_UNIT),
        Column("clip_index", pa.int32(), bounds=(0, None),
               doc="position of the turn in its video, from 0", unit="count"),
        Column("start_s", pa.float64(), bounds=(0, None),
               doc="start of the turn, from the start of the video", unit="s"),
        Column("end_s", pa.float64(), bounds=(0, None),
               doc="end of the turn, from the start of the video", unit="s"),
        Column("speaker", pa.string(), choices=SPEAKERS,
               doc="who speaks in this clip: host | guest | other (a third voice)",
               unit=NO_UNIT),
        Column("confidence", pa.float32(), bounds=(0, 1),
               doc="speaker-label confidence (mean posterior of the smoothed labels)",
               unit="0-1"),
        Column("source", pa.string(), choices=SOURCES,
               doc="estimated (speaker stage) | ground_truth (Synth Show fast mode)",
               unit=NO_UNIT),
        Column("kept", pa.bool_(), doc="kept by the speaker stage (a host or guest turn, "
               "long enough); the pose verdict is in `clip_poses`", unit=NO_UNIT),
        Column("drop_reason", pa.string(), nullable=True,
               doc="why the speaker stage dropped the clip", unit=NO_UNIT),
    ),
    primary_key=("clip_id",),
    partition_by=("show", "video_id"),
    extra_invariants=(
        rule("end_after_start", "end_s must be greater than start_s",
             pl.col("end_s") > pl.col("start_s"), ("start_s", "end_s")),
        rule("dropped_has_reason", "a clip with kept=false must have a drop_reason",
             pl.col("kept") | pl.col("drop_reason").is_not_null(), ("kept", "drop_reason")),
    ),
)
