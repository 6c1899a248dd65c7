"""samples: listening/speaking training windows (paper V), with provenance and split.

Built by tasks/learning/samples.py (window, word and mask rules are documented there). A sample
is traced back to its video by (show, video_id, clip_id, start_frame) or (start_s, end_s).
"""

import polars as pl
import pyarrow as pa

from storage_schemas.core.skeleton import MAX_STEPS, STEP_DIM, WORD_DIM
from storage_schemas.core.vocab import KINDS, LISTENING, METHODS, ROLES, SPLITS
from storage_schemas.table import NO_UNIT, Column, TableSpec, keypoints, rule

TABLE = TableSpec(
    name="samples",
    doc=(
        "Windows of 70 frames (7 steps x 10 frames) and up to 7 words. Listening: speaker's "
        "words + speaker's steps -> listener's steps. Speaking: words -> speaker's steps."
    ),
    columns=(
        Column("method", pa.string(), choices=METHODS,
               doc="normalisation of the steps (paper IV-E): individual | global | vector",
               unit=NO_UNIT),
        Column("kind", pa.string(), choices=KINDS, doc="listening | speaking (paper V)",
               unit=NO_UNIT),
        Column("show", pa.string(), doc="show name (manifest `name`)", unit=NO_UNIT),
        Column("video_id", pa.string(), doc="the window's video (videos.video_id)",
               unit=NO_UNIT),
        Column("sample_id", pa.string(), doc="<clip_id>-f<start_frame:06d>", unit=NO_UNIT),
        Column("clip_id", pa.string(), doc="the window's clip (clips.clip_id)", unit=NO_UNIT),
        Column("start_frame", pa.int32(), bounds=(0, None),
               doc="first frame of the window (25 fps frame index in the video)",
               unit="frames"),
        Column("start_s", pa.float64(), bounds=(0, None), doc="start_frame / 25 fps", unit="s"),
        Column("end_s", pa.float64(), bounds=(0, None),
               doc="end of the window's last step: (start_frame + 10 n_steps) / 25 fps",
               unit="s"),
        Column("split", pa.string(), choices=SPLITS,
               doc="train | val | test, by a stable hash of the video id (80/10/10)",
               unit=NO_UNIT),
        Column("speaker_role", pa.string(), choices=ROLES,
               doc="who speaks in the clip (whose words and input steps)", unit=NO_UNIT),
        Column("target_role", pa.string(), choices=ROLES,
               doc="whose motion is the target: the listener (listening) or the speaker "
                   "(speaking); the learning target (paper Table III) filters on it",
               unit=NO_UNIT),
        Column("words", pa.list_(pa.string()), doc="at most 7 words, in time order",
               unit=NO_UNIT),
        Column("n_words", pa.int8(), bounds=(0, MAX_STEPS), doc="words kept (True in word_mask)",
               unit="count"),
        Column("n_words_spoken", pa.int16(), bounds=(0, None),
               doc="words whose midpoint lies in the window, before the 7-word cap",
               unit="count"),
        Column("n_steps", pa.int8(), bounds=(1, MAX_STEPS),
               doc="real 10-frame steps (True in step_mask)", unit="steps"),
        Column("word_vectors", keypoints(MAX_STEPS * WORD_DIM),
               doc="(7, 360) Word2Vec vectors of the words, zero-padded", unit="dimensionless"),
        Column("word_mask", pa.list_(pa.bool_(), MAX_STEPS), doc="(7,) True for real words",
               unit=NO_UNIT),
        Column("oov_mask", pa.list_(pa.bool_(), MAX_STEPS),
               doc="(7,) True where the word is out of the word model's vocabulary",
               unit=NO_UNIT),
        Column("input_steps", keypoints(MAX_STEPS * STEP_DIM), nullable=True,
               doc="(7, 360) speaker's steps, 10 frames x 36 features each, zero-padded "
                   "(listening only; the features of `poses_normalized`)",
               unit="dimensionless"),
        Column("target_steps", keypoints(MAX_STEPS * STEP_DIM),
               doc="(7, 360) target person's steps, 10 frames x 36 features, zero-padded",
               unit="dimensionless"),
        Column("step_mask", pa.list_(pa.bool_(), MAX_STEPS), doc="(7,) True for real steps",
               unit=NO_UNIT),
        Column("word_model_id", pa.string(), doc="fingerprint of the Word2Vec model used",
               unit=NO_UNIT),
    ),
    primary_key=("method", "kind", "sample_id"),
    partition_by=("method", "kind", "show", "video_id"),
    extra_invariants=(
        rule("input_steps_iff_listening",
             "input_steps must be set for listening samples and null for speaking samples",
             (pl.col("kind") == LISTENING) == pl.col("input_steps").is_not_null(),
             ("kind", "input_steps")),
        rule("end_after_start", "end_s must be greater than start_s",
             pl.col("end_s") > pl.col("start_s"), ("start_s", "end_s")),
        rule("n_steps_matches_mask", "n_steps must equal the number of True in step_mask",
             pl.col("step_mask").arr.sum() == pl.col("n_steps"), ("n_steps", "step_mask")),
        rule("n_words_matches_mask", "n_words must equal the number of True in word_mask",
             pl.col("word_mask").arr.sum() == pl.col("n_words"), ("n_words", "word_mask")),
        rule("target_role_matches_kind",
             "the target is the listener (listening) or the speaker (speaking)",
             (pl.col("kind") == LISTENING) == (pl.col("target_role") != pl.col("speaker_role")),
             ("kind", "speaker_role", "target_role")),
    ),
)
