"""samples: listening/speaking training windows (paper V), with provenance and split."""

import pyarrow as pa

from storage_schemas.skeleton import MAX_STEPS, STEP_DIM, WORD_DIM
from storage_schemas.table import Column, TableSpec, keypoints

KINDS = ("listening", "speaking")
SPLITS = ("train", "val", "test")

TABLE = TableSpec(
    name="samples",
    doc=(
        "Windows of 70 frames (7 steps x 10 frames) and up to 7 words. Listening: speaker's "
        "words + speaker's steps -> listener's steps. Speaking: words -> speaker's steps."
    ),
    columns=(
        Column("method", pa.string(), choices=("individual", "global", "vector")),
        Column("kind", pa.string(), choices=KINDS),
        Column("show", pa.string()),
        Column("video_id", pa.string()),
        Column("sample_id", pa.string()),
        Column("clip_id", pa.string()),
        Column("start_frame", pa.int32(), bounds=(0, None)),
        Column("split", pa.string(), choices=SPLITS),
        Column("speaker_role", pa.string(), choices=("host", "guest")),
        Column("target_role", pa.string(), choices=("host", "guest")),
        Column("words", pa.list_(pa.string()), doc="at most 7 words, in time order"),
        Column("n_words", pa.int8(), bounds=(0, MAX_STEPS)),
        Column("n_steps", pa.int8(), bounds=(1, MAX_STEPS)),
        Column("word_vectors", keypoints(MAX_STEPS * WORD_DIM), doc="(7, 360), zero-padded"),
        Column("word_mask", pa.list_(pa.bool_(), MAX_STEPS)),
        Column("input_steps", keypoints(MAX_STEPS * STEP_DIM), nullable=True,
               doc="(7, 360) speaker's steps (listening only)"),
        Column("target_steps", keypoints(MAX_STEPS * STEP_DIM), doc="(7, 360)"),
        Column("step_mask", pa.list_(pa.bool_(), MAX_STEPS)),
        Column("word_model_id", pa.string(), doc="fingerprint of the Word2Vec model used"),
    ),
    primary_key=("method", "kind", "sample_id"),
    partition_by=("method", "kind", "show", "video_id"),
)
