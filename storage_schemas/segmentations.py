"""segmentations: the speaker stage's verdict on each whole video (paper IV-A).

Written only by the speaker stage (`segment_speakers`): one row per video, beside its `clips`.
A video's verdicts say when its clips should not be trusted as they are: `host not found` (no
voice is clearly the enrolled host's; its clips are dropped), `one voice` (the clustering found
a single voice), `more voices than the manifest says` (third voices, dropped as `other`).
"""

import pyarrow as pa

from storage_schemas.table import NO_UNIT, Column, TableSpec

TABLE = TableSpec(
    name="segmentations",
    doc="Per video: the voices the speaker stage found, their roles and its verdicts.",
    columns=(
        Column("show", pa.string(), doc="show name (manifest `name`)", unit=NO_UNIT),
        Column("video_id", pa.string(), doc="the video judged (videos.video_id)", unit=NO_UNIT),
        Column("guests", pa.int32(), bounds=(1, None),
               doc="guests the manifest says this video has (its [[sources]] entry's `guests`, "
                   "else [show] `guests`, default 1)", unit="people"),
        Column("n_voices", pa.int32(), bounds=(0, None),
               doc="voices the clustering found (0: no speech)", unit="voices"),
        Column("voices", pa.string(),
               doc="each voice's role and speech, e.g. 'host 88.0 s, guest 107.1 s'", unit=NO_UNIT),
        Column("host_similarity", pa.float32(), bounds=(-1, 1), nullable=True,
               doc="cosine of the voice closest to the host's enrollment", unit="cosine"),
        Column("host_margin", pa.float32(), bounds=(-2, 2), nullable=True,
               doc="that cosine minus the next voice's (null with one voice)", unit="cosine"),
        Column("speech_s", pa.float64(), bounds=(0, None), doc="seconds of speech (VAD)", unit="s"),
        Column("verdicts", pa.string(), nullable=True,
               doc="'; '-joined verdicts (storage_schemas.core.vocab.VERDICTS); null: none",
               unit=NO_UNIT),
    ),
    primary_key=("show", "video_id"),
    partition_by=("show", "video_id"),
)
