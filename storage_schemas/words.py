"""words: every spoken word with its timing, assigned to the clip it falls in."""

import polars as pl
import pyarrow as pa

from storage_schemas.core.vocab import SPEAKERS
from storage_schemas.table import NO_UNIT, Column, TableSpec, increasing, rule

SOURCES = ("json3", "vtt", "srt", "synth", "asr", "ground_truth")

TABLE = TableSpec(
    name="words",
    doc="Caption/ASR words with start/end times; `approximate` when only cue-level times existed.",
    columns=(
        Column("show", pa.string(), doc="show name (manifest `name`)", unit=NO_UNIT),
        Column("video_id", pa.string(), doc="the word's video (videos.video_id)", unit=NO_UNIT),
        Column("clip_id", pa.string(), doc="clip the word's midpoint falls in", unit=NO_UNIT),
        Column("word_index", pa.int32(), bounds=(0, None), doc="position within the clip",
               unit="count"),
        Column("word", pa.string(), doc="normalised token (lower case, no punctuation)",
               unit=NO_UNIT),
        Column("raw", pa.string(), nullable=True, doc="the token as the caption wrote it",
               unit=NO_UNIT),
        Column("start_s", pa.float64(), bounds=(0, None),
               doc="start of the word, from the start of the video", unit="s"),
        Column("end_s", pa.float64(), bounds=(0, None),
               doc="end of the word, from the start of the video", unit="s"),
        Column("speaker", pa.string(), nullable=True, choices=SPEAKERS,
               doc="who says it (the clip's speaker, or the caption's voice tag)", unit=NO_UNIT),
        Column("source", pa.string(), choices=SOURCES,
               doc="where the time came from: json3 | vtt | srt | synth | asr | ground_truth",
               unit=NO_UNIT),
        Column("approximate", pa.bool_(), doc="time spread over a cue, not a word offset",
               unit=NO_UNIT),
    ),
    primary_key=("clip_id", "word_index"),
    partition_by=("show", "video_id"),
    extra_invariants=(
        rule("end_not_before_start", "end_s must not be before start_s",
             pl.col("end_s") >= pl.col("start_s"), ("start_s", "end_s")),
        increasing("word_index", within=("clip_id",)),
    ),
)
