"""clips: a video cut at every change of speaker (paper IV-A); kept or dropped with a reason."""

import polars as pl
import pyarrow as pa

from storage_schemas.core.vocab import SPEAKERS
from storage_schemas.table import Column, TableSpec, rule

SOURCES = ("estimated", "ground_truth")

TABLE = TableSpec(
    name="clips",
    doc="Speaker turns: who speaks from start_s to end_s; `kept` after speaker and pose filters.",
    columns=(
        Column("show", pa.string()),
        Column("video_id", pa.string()),
        Column("clip_id", pa.string(), doc="<video_id>-c<NNNN>, unique across the data root"),
        Column("clip_index", pa.int32(), bounds=(0, None)),
        Column("start_s", pa.float64(), bounds=(0, None)),
        Column("end_s", pa.float64(), bounds=(0, None)),
        Column("speaker", pa.string(), choices=SPEAKERS, doc="who speaks in this clip"),
        Column("confidence", pa.float32(), bounds=(0, 1), doc="speaker-label confidence"),
        Column("source", pa.string(), choices=SOURCES),
        Column("has_words", pa.bool_(), doc="captions or ASR gave words for this clip"),
        Column("kept", pa.bool_()),
        Column("drop_reason", pa.string(), nullable=True, doc="why a clip was dropped"),
        Column("n_frames", pa.int32(), nullable=True, doc="pose frames written for the clip"),
        Column("two_person_fraction", pa.float32(), nullable=True, bounds=(0, 1)),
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
