"""Rows are built from a table's declaration: every column, nothing undeclared."""

from __future__ import annotations

import pytest

from storage_schemas import get_table
from storage_schemas.core.errors import SchemaError


def test_row_fills_every_declared_column_in_order() -> None:
    videos = get_table("videos")
    row = videos.row(show="s", video_id="v", source="x.mp4", source_kind="local",
                     status="failed", error="not a video", attempts=1, ingested_at=None)
    assert list(row) == videos.column_names
    assert row["error"] == "not a video" and row["media_path"] is None


def test_row_refuses_unknown_and_missing_columns_by_name() -> None:
    videos = get_table("videos")
    with pytest.raises(SchemaError, match=r"unknown columns \['colour'\]"):
        videos.row(show="s", video_id="v", source="x", source_kind="local", status="ok",
                   attempts=1, ingested_at=None, colour="red")
    with pytest.raises(SchemaError, match=r"missing columns \['status'"):
        videos.row(show="s", video_id="v", source="x", source_kind="local")
