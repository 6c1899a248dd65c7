"""samples: listening/speaking training windows (paper V), with provenance and split.

Built by tasks/learning/samples.py (window, word and mask rules are documented there). A sample
is traced back to its video by (show, video_id, clip_id, start_frame) or (start_s, end_s).
"""

import polars as pl
import pyarrow as pa

from storage_schemas.core.skeleton import MAX_STEPS, STEP_DIM, WORD_DIM
from storage_schemas.core.vocab import KINDS, METHODS, ROLES, SPLITS
from storage_schemas.table import Column, TableSpec, keypoints, rule

TABLE = TableSpec(
    name="samples",
    doc=(
        "Windows of 70 frames (7 steps x 10 frames) and up to 7 words. Listening: speaker's "
        "words + speaker's steps -> listener's steps. Speaking: words -> speaker's steps."
    ),
    columns=(
        Column("method", pa.string(), choices=METHODS),
        Column("kind", pa.string(), choices=KINDS),
        Column("show", pa.string()),
        Column("video_id", pa.string()),
        Column("sample_id", pa.string(), doc="<clip_id>-f<start_frame:06d>"),
        Column("clip_id", pa.string()),
        Column("start_frame", pa.int32(), bounds=(0, None),
               doc="first frame of the window (25 fps frame index in the video)"),
        Column("start_s", pa.float64(), bounds=(0, None), doc="start_frame / 25 fps"),
        Column("end_s", pa.float64(), bounds=(0, None),
               doc="end of the window's last step: (start_frame + 10 n_steps) / 25 fps"),
        Column("split", pa.string(), choices=SPLITS),
        Column("speaker_role", pa.string(), choices=ROLES,
               doc="who speaks in the clip (whose words and input steps)"),
        Column("target_role", pa.string(), choices=ROLES,
               doc="whose motion is the target: the listener (listening) or the speaker "
                   "(speaking); the learning target (paper Table III) filters on it"),
        Column("words", pa.list_(pa.string()), doc="at most 7 words, in time order"),
        Column("n_words", pa.int8(), bounds=(0, MAX_STEPS)),
        Column("n_words_spoken", pa.int16(), bounds=(0, None),
               doc="words whose midpoint lies in the window, before the 7-word cap"),
        Column("n_steps", pa.int8(), bounds=(1, MAX_STEPS)),
        Column("word_vectors", keypoints(MAX_STEPS * WORD_DIM), doc="(7, 360), zero-padded"),
        Column("word_mask", pa.list_(pa.bool_(), MAX_STEPS), doc="True for real words"),
        Column("oov_mask", pa.list_(pa.bool_(), MAX_STEPS),
               doc="True where the word is out of the word model's vocabulary"),
        Column("input_steps", keypoints(MAX_STEPS * STEP_DIM), nullable=True,
               doc="(7, 360) speaker's steps (listening only)"),
        Column("target_steps", keypoints(MAX_STEPS * STEP_DIM), doc="(7, 360)"),
        Column("step_mask", pa.list_(pa.bool_(), MAX_STEPS), doc="True for real steps"),
        Column("word_model_id", pa.string(), doc="fingerprint of the Word2Vec model used"),
    ),
    primary_key=("method", "kind", "sample_id"),
    partition_by=("method", "kind", "show", "video_id"),
    extra_invariants=(
        rule("input_steps_iff_listening",
             "input_steps must be set for listening samples and null for speaking samples",
             (pl.col("kind") == "listening") == pl.col("input_steps").is_not_null(),
             ("kind", "input_steps")),
        rule("end_after_start", "end_s must be greater than start_s",
             pl.col("end_s") > pl.col("start_s"), ("start_s", "end_s")),
        rule("n_steps_matches_mask", "n_steps must equal the number of True in step_mask",
             pl.col("step_mask").arr.sum() == pl.col("n_steps"), ("n_steps", "step_mask")),
        rule("n_words_matches_mask", "n_words must equal the number of True in word_mask",
             pl.col("word_mask").arr.sum() == pl.col("n_words"), ("n_words", "word_mask")),
        rule("target_role_matches_kind",
             "the target is the listener (listening) or the speaker (speaking)",
             (pl.col("kind") == "listening") == (pl.col("target_role") != pl.col("speaker_role")),
             ("kind", "speaker_role", "target_role")),
    ),
)
