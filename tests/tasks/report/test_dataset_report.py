"""Pieces of the dataset report: the timeline SVG and the skeleton drawing (the page itself is
tested end to end in a headless browser, tests/flows/test_build_dataset.py)."""

from __future__ import annotations

import numpy as np
import polars as pl

from storage_schemas.core.skeleton import N_KEYPOINTS
from tasks.report.dataset import draw_skeletons, timeline_svg


def test_timeline_has_one_bar_per_turn_and_escapes_reasons() -> None:
    clips = pl.DataFrame({"clip_id": ["a-c0000", "a-c0001"], "speaker": ["host", "guest"],
                          "start_s": [0.0, 4.0], "end_s": [4.0, 9.0], "usable": [True, False],
                          "drop_reason": [None, "too <short>"], "pose_drop_reason": [None, None]})
    svg = timeline_svg(clips, 10.0, width=100)
    assert svg.count("<title>") == 2
    assert "too &lt;short&gt;" in svg and "<short>" not in svg
    assert 'width="40.0"' in svg  # 4 s of 10 s on 100 px
    assert 'opacity="0.3"' in svg  # the dropped turn is faded


def test_skeletons_are_drawn_where_the_keypoints_are() -> None:
    frame = np.zeros((100, 200, 3), np.uint8)
    points = np.tile([[0.25, 0.5]], (N_KEYPOINTS, 1)).astype(np.float32)
    points[:, 0] += np.linspace(0, 0.1, N_KEYPOINTS)
    drawn = draw_skeletons(frame, {"host": points})
    assert drawn.shape == frame.shape and frame.sum() == 0  # the input is untouched
    assert drawn[45:55, 45:75].sum() > 0 and drawn[:, 120:].sum() == 0


def test_a_video_that_cannot_be_drawn_is_noted_and_the_report_still_written(
        tmp_path) -> None:
    from storage_schemas import TABLES, io
    from storage_schemas.core.settings import Settings
    from tasks.report.dataset import write_dataset_report
    from tests.storage_schemas.factories import partition_of, valid_rows

    settings = Settings(data_root=str(tmp_path / "data"))
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "broken.mp4").write_bytes(b"not a video")
    for name in ("videos", "clips", "clip_poses", "poses"):
        rows = valid_rows(TABLES[name], n=2)
        if name == "videos":
            rows = [{**r, "video_id": "vid-001", "media_path": "broken.mp4"} for r in rows[:1]]
        io.write_partition(name, rows, settings, **partition_of(TABLES[name]))
    result = write_dataset_report("synth", settings)
    page = (tmp_path / "data" / "reports" / "synth" / "index.html").read_text()
    assert result.videos == 1 and "vid-001" in page
    assert "could not draw this video" in page or "thumb-" not in page
