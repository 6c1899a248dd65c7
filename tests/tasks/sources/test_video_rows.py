"""`VideoRecord`: what ingesting a source gives the build, a `videos` row built from the table
declaration with typed access; the download stage's helpers and the flow's outcomes read it."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest

from flows.reporting import row_outcomes
from storage_schemas.core.errors import SchemaError
from storage_schemas.videos import FAILED, OK
from storage_schemas.videos import TABLE as VIDEOS
from tasks.sources.download import merge_audio_failures, one_row_per_video
from tasks.sources.local import ingest_local
from tasks.sources.source import Source
from tasks.sources.video_rows import VideoRecord, failed_row
from tests.tasks.media_factory import make_mp4


@pytest.fixture(scope="module")
def mp4(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_mp4(tmp_path_factory.mktemp("media") / "ep1.mp4", seconds=1.0)


def test_an_ingested_file_is_a_record_with_every_declared_column(mp4: Path) -> None:
    record = ingest_local("s", Source("local", str(mp4), "ep1"))
    assert isinstance(record, VideoRecord)
    assert list(record) == list(VIDEOS.column_names)  # the row, in declared order
    assert record.ok and record["status"] == OK and record.error is None
    assert record.video_id == "ep1" and record.media_path == str(mp4)
    assert record.captions_path is None and record.captions_format is None
    assert pickle.loads(pickle.dumps(record)) == record  # Prefect persists task results


def test_a_missing_file_is_a_failed_record_saying_why(tmp_path: Path) -> None:
    record = ingest_local("s", Source("local", str(tmp_path / "gone.mp4"), "gone"))
    assert not record.ok and record["status"] == FAILED
    assert record.error is not None and "file not found" in record.error


def test_a_record_is_only_a_declared_row() -> None:
    with pytest.raises(SchemaError, match="table videos: unknown columns \\['colour'\\]"):
        VideoRecord({**failed_row("s", Source("url", "http://x/a.mp4", "a"), "a", "404"),
                     "colour": "red"})
    with pytest.raises(SchemaError, match="missing columns .*'status'"):
        VideoRecord({"show": "s", "video_id": "a"})


def test_audio_failures_and_duplicates_are_resolved_on_records(mp4: Path) -> None:
    good = ingest_local("s", Source("local", str(mp4), "ep1"))
    bad = failed_row("s", Source("url", "http://x/ep1.mp4", "ep1"), "ep1", "HTTP 404")
    other = failed_row("s", Source("url", "http://x/ep2.mp4", "ep2"), "ep2", "HTTP 500")
    kept, dropped = one_row_per_video([bad, good, other])
    assert [r.video_id for r in kept] == ["ep1", "ep2"] and kept[0] is good  # ok wins
    assert dropped == [f"ep1 ({mp4})"]
    merged = merge_audio_failures(kept, {"ep1": "no audio stream"})
    assert not merged[0].ok and merged[0].error == "audio: no audio stream"
    assert good.ok  # records are values: the original is unchanged
    assert merged[1] is other  # a failed record keeps its own reason
    outcomes = row_outcomes("download", merged)
    assert [(o.item, o.state, o.ok) for o in outcomes] == [("ep1", "Failed", False),
                                                          ("ep2", "Failed", False)]
    assert outcomes[1].message == "HTTP 500"
