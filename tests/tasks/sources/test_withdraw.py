"""withdraw: a video that left the manifest (or failed) leaves every per-video table, in one
pass; the Synth Show's ground-truth episodes are not manifest videos and stay (real tables)."""

from __future__ import annotations

from storage_schemas import TABLES, io
from storage_schemas.core.settings import Settings
from tasks.sources.withdraw import PER_VIDEO_TABLES, pipeline_videos, withdraw
from tests.storage_schemas.factories import partition_of, valid_rows


def _write_video(settings: Settings, video_id: str, ground_truth: bool = False) -> None:
    for table in PER_VIDEO_TABLES:
        spec = TABLES[table]
        partition = {**partition_of(spec), "show": "synth", "video_id": video_id}
        rows = [{**row, **{k: v for k, v in partition.items() if k in row},
                 **({"source": "ground_truth"} if ground_truth and "source" in row else {}),
                 **({"clip_id": f"{video_id}-{row['clip_id']}"} if "clip_id" in row else {})}
                for row in valid_rows(spec, 2)]
        io.write_partition(spec, rows, settings, **partition)


def test_withdrawn_and_failed_videos_leave_every_table_ground_truth_stays(
        settings: Settings) -> None:
    for video in ("kept", "withdrawn", "failed"):
        _write_video(settings, video)
    _write_video(settings, "truth", ground_truth=True)
    assert pipeline_videos(settings, "synth") == {"kept", "withdrawn", "failed"}

    result = withdraw("synth", ["kept"], settings)

    assert result.video_ids == ("failed", "withdrawn")
    for table in PER_VIDEO_TABLES:
        left = set(io.read(table, settings, show="synth").get_column("video_id"))
        assert left == {"kept", "truth"}, table
    assert withdraw("synth", ["kept"], settings).video_ids == ()  # idempotent
