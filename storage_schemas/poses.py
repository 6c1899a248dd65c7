"""poses: per frame and person, 2D keypoints and the 12 3D keypoints in the paper's frame."""

import pyarrow as pa

from storage_schemas.core.skeleton import N_KEYPOINTS
from storage_schemas.core.vocab import ROLES
from storage_schemas.table import NO_UNIT, Column, TableSpec, increasing, keypoints

SOURCES = ("mediapipe", "ground_truth")
# Where in the picture a person was found: the whole frame (a two-shot), or one panel of a split
# screen (tasks/pose/layout.py); keypoints_2d are full-frame coordinates either way.
PANEL_FULL, PANEL_LEFT, PANEL_RIGHT, PANEL_INSET = "full", "left", "right", "inset"
PANELS = (PANEL_FULL, PANEL_LEFT, PANEL_RIGHT, PANEL_INSET)

# One person in one frame: the key columns `poses` and `poses_normalized` share.
PERSON_FRAME: tuple[Column, ...] = (
    Column("show", pa.string(), doc="show name (manifest `name`)", unit=NO_UNIT),
    Column("video_id", pa.string(), doc="the frame's video (videos.video_id)", unit=NO_UNIT),
    Column("clip_id", pa.string(), doc="the clip the frame belongs to (clips.clip_id)",
           unit=NO_UNIT),
    Column("frame", pa.int32(), bounds=(0, None), doc="frame index at 25 fps in the video",
           unit="frames"),
    Column("time_s", pa.float64(), bounds=(0, None),
           doc="frame / 25 fps: time from the start of the video", unit="s"),
    Column("role", pa.string(), choices=ROLES, doc="whose keypoints: host | guest",
           unit=NO_UNIT),
)

TABLE = TableSpec(
    name="poses",
    doc=(
        "Keypoints of both people in every kept frame (25 fps): 2D in normalised image "
        "coordinates (x, y per keypoint), 3D in metres in the paper's frame (z up), visibility."
    ),
    columns=(
        *PERSON_FRAME,
        Column("track_id", pa.int32(), doc="tracker identity within the clip (never across a "
               "camera cut)", unit=NO_UNIT),
        Column("shot", pa.int32(), bounds=(0, None),
               doc="camera shot within the clip: the number of cuts before this frame (a "
                   "track, a run of frames or a training window never spans two shots)",
               unit=NO_UNIT),
        Column("panel", pa.string(), choices=PANELS,
               doc="the picture the person was found in: full (the whole frame: a two-shot; "
                   "with an inset: the frame around it) | left / right (that panel of a split "
                   "screen, estimated on its own) | inset (a picture-in-picture inset); "
                   "keypoints_2d are full-frame coordinates either way",
               unit=NO_UNIT),
        Column("speaking", pa.bool_(), doc="this person is the clip's speaker", unit=NO_UNIT),
        Column("keypoints_2d", keypoints(2 * N_KEYPOINTS),
               doc="(12, 2) row-major in SKELETON order, x / width and y / height (a joint off "
                   "screen falls slightly outside [0, 1]; its visibility is low); by name in "
                   "the view `pose_keypoints`",
               unit="image fraction"),
        Column("keypoints_3d", keypoints(3 * N_KEYPOINTS),
               doc="(12, 3) row-major in SKELETON order, the paper's frame (z up); source "
                   "mediapipe: hip-centred world landmarks (x, z, -y); by name in the view "
                   "`pose_keypoints`",
               unit="m"),
        Column("visibility", keypoints(N_KEYPOINTS), bounds=(0, 1),
               doc="(12,) per keypoint, MediaPipe's visibility (a derived keypoint: the "
                   "minimum of its sources)", unit="0-1"),
        Column("swap_repaired", pa.bool_(), doc="tracker swapped identities back in this frame",
               unit=NO_UNIT),
        Column("implausible", pa.bool_(),
               doc="the 3D body cannot be real (a bone changed length, an elbow folded shut, a "
                   "joint jumped: tasks/pose/plausibility.py); never valid training data",
               unit=NO_UNIT),
        Column("source", pa.string(), choices=SOURCES,
               doc="mediapipe (pose stage) | ground_truth (Synth Show fast mode)", unit=NO_UNIT),
    ),
    primary_key=("clip_id", "role", "frame"),
    partition_by=("show", "video_id"),
    extra_invariants=(increasing("frame", within=("clip_id", "role")),),
)
