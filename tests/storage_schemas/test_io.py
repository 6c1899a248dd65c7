"""The one writer and reader: round-trips, invariants, atomicity, idempotence, pruning, ids."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import polars as pl
import pyarrow as pa
import pytest

from storage_schemas import TABLES, io
from storage_schemas.core.errors import InvalidIdError, InvariantError, SchemaError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import SKELETON
from tests.helpers import REPO_ROOT
from tests.storage_schemas.factories import partition_of, valid_rows

ALL_TABLES = sorted(TABLES)


@pytest.mark.parametrize("name", ALL_TABLES)
def test_every_schema_round_trips(settings: Settings, name: str) -> None:
    spec = TABLES[name]
    rows = valid_rows(spec)
    result = io.write_partition(spec, rows, settings, **partition_of(spec))
    assert result.rows == len(rows)
    back = io.read(spec, settings)
    assert back.columns == spec.column_names
    expected = pl.from_arrow(pa.Table.from_pylist(rows, schema=spec.schema))
    assert back.sort(list(spec.primary_key)).equals(expected.sort(list(spec.primary_key)))
    # fixed-size keypoint lists come back as polars Arrays (docs/design.md)
    for column in spec.columns:
        if pa.types.is_fixed_size_list(column.type):
            assert isinstance(back.schema[column.name], pl.Array)


def _invariant_cases():
    for name in ALL_TABLES:
        spec = TABLES[name]
        for column in spec.columns:
            if column.name in spec.partition_by:
                continue
            if not column.nullable:
                yield pytest.param(name, column.name, None, "must not be null",
                                   id=f"{name}.{column.name}-null")
            if column.choices:
                yield pytest.param(name, column.name, "bogus", "must be one of",
                                   id=f"{name}.{column.name}-choice")
            if column.bounds and column.bounds[0] is not None and not pa.types.is_list(
                    column.type) and not pa.types.is_fixed_size_list(column.type):
                bad = column.bounds[0] - 1
                bad = int(bad) if pa.types.is_integer(column.type) else float(bad)
                yield pytest.param(name, column.name, bad, "must lie in",
                                   id=f"{name}.{column.name}-range")


@pytest.mark.parametrize(("name", "column", "bad", "message"), list(_invariant_cases()))
def test_each_column_invariant_rejects_a_bad_row(
    settings: Settings, name: str, column: str, bad: object, message: str
) -> None:
    spec = TABLES[name]
    rows = valid_rows(spec)
    rows[-1][column] = bad  # the last row (a one-row-per-partition table has one)
    with pytest.raises((InvariantError, SchemaError)) as info:
        io.write_partition(spec, rows, settings, **partition_of(spec))
    text = str(info.value)
    assert name in text and column in text
    if isinstance(info.value, InvariantError):
        assert message in text
    assert io.partitions(spec, settings) == []
    assert io.table_version(spec, settings) is None  # nothing committed


@pytest.mark.parametrize("name", ALL_TABLES)
def test_duplicate_primary_key_is_rejected(settings: Settings, name: str) -> None:
    spec = TABLES[name]
    rows = valid_rows(spec)
    rows.append(dict(rows[0]))
    with pytest.raises(InvariantError, match="must be unique"):
        io.write_partition(spec, rows, settings, **partition_of(spec))


ROW_RULES = [
    ("clips", {"end_s": 0.0, "start_s": 1.0}, "end_s must be greater than start_s"),
    ("clips", {"kept": False, "drop_reason": None}, "must have a drop_reason"),
    ("words", {"end_s": 0.0, "start_s": 1.0}, "end_s must not be before start_s"),
    ("videos", {"status": "ok", "sha256": None}, "must have media_path and sha256"),
    ("videos", {"status": "failed", "error": None}, "must say why"),
    ("normalization_stats", {"k_max": [-1.0, 1.0, 1.0]}, "k_max must exceed k_min"),
    ("samples", {"end_s": 0.0, "start_s": 1.0}, "end_s must be greater than start_s"),
    ("samples", {"n_steps": 3}, "n_steps must equal"),
    ("samples", {"n_words": 2}, "n_words must equal"),
    ("samples", {"target_role": "guest"}, "the target is the listener"),
    ("samples", {"input_steps": None}, "input_steps must be set for listening"),
]


@pytest.mark.parametrize("name", ALL_TABLES)
def test_an_empty_partition_can_be_written(settings: Settings, name: str) -> None:
    spec = TABLES[name]
    result = io.write_partition(spec, [], settings, **partition_of(spec))
    assert result.rows == 0
    assert io.read(spec, settings).height == 0


@pytest.mark.parametrize(("name", "change", "message"), ROW_RULES)
def test_declared_row_rules(settings: Settings, name: str, change: dict, message: str) -> None:
    spec = TABLES[name]
    rows = valid_rows(spec)
    rows[0].update(change)
    with pytest.raises(InvariantError, match=message):
        io.write_partition(spec, rows, settings, **partition_of(spec))


@pytest.mark.parametrize(("name", "column", "group"), [
    ("poses", "frame", "clip_id"), ("words", "word_index", "clip_id")])
def test_order_within_group_is_enforced(settings: Settings, name: str, column: str,
                                        group: str) -> None:
    spec = TABLES[name]
    rows = valid_rows(spec, n=2)
    for i, row in enumerate(rows):
        row[group] = "same"
        row[column] = 5 - i  # decreasing
    with pytest.raises(InvariantError, match=f"{column} must strictly increase"):
        io.write_partition(spec, rows, settings, **partition_of(spec))


def test_schema_mismatch_names_table_column_and_rows(settings: Settings) -> None:
    rows = valid_rows("clips")
    rows[2]["start_s"] = "not a number"
    with pytest.raises(SchemaError) as info:
        io.write_partition("clips", pl.DataFrame(rows, infer_schema_length=None), settings,
                           show="synth", video_id="vid-001")
    assert "clips" in str(info.value) and "start_s" in str(info.value)
    assert "not a number" in str(info.value)


def test_missing_and_undeclared_columns_are_named(settings: Settings) -> None:
    rows = valid_rows("clips")
    for row in rows:
        del row["confidence"]
        row["colour"] = "red"
    with pytest.raises(SchemaError, match=r"missing columns \['confidence'\].*\['colour'\]"):
        io.write_partition("clips", rows, settings, show="synth", video_id="vid-001")


def test_partition_column_must_match_partition(settings: Settings) -> None:
    rows = valid_rows("clips")
    rows[0]["video_id"] = "other"
    with pytest.raises(SchemaError, match="partition being written"):
        io.write_partition("clips", rows, settings, show="synth", video_id="vid-001")


def test_writing_a_partition_twice_keeps_each_row_once(settings: Settings) -> None:
    rows = valid_rows("clips")
    io.write_partition("clips", rows, settings, show="synth", video_id="vid-001")
    io.write_partition("clips", rows, settings, show="synth", video_id="vid-001")
    assert io.read("clips", settings).height == len(rows)
    io.write_partition("clips", rows[:1], settings, show="synth", video_id="vid-001")
    assert io.read("clips", settings).height == 1


def test_identical_rewrite_commits_nothing(settings: Settings) -> None:
    rows = valid_rows("clips")
    first = io.write_partition("clips", rows, settings, show="synth", video_id="vid-001")
    again = io.write_partition("clips", rows, settings, show="synth", video_id="vid-001")
    assert first.committed and not again.committed
    assert again.version == first.version == io.table_version("clips", settings)
    assert again.fingerprint == first.fingerprint == io.fingerprint(
        "clips", settings, show="synth", video_id="vid-001")


def test_every_write_is_one_version_and_old_versions_stay_readable(settings: Settings) -> None:
    io.write_partition("clips", valid_rows("clips", n=2), settings, show="synth",
                       video_id="vid-001")
    second = io.write_partition("clips", valid_rows("clips", n=3), settings, show="synth",
                                video_id="vid-001")
    assert second.version == 1
    assert io.scan("clips", settings, version=0).collect().height == 2
    assert io.read("clips", settings).height == 3
    assert io.history("clips", settings)[0]["operation"] == "WRITE"


def test_delete_where_removes_every_matching_partition_in_one_commit(settings: Settings) -> None:
    spec = TABLES["poses_normalized"]
    for method in ("individual", "vector"):
        rows = valid_rows(spec)
        for row in rows:
            row["method"] = method
        io.write_partition(spec, rows, settings, method=method, show="synth",
                           video_id="vid-001")
    before = io.table_version(spec, settings)
    assert io.delete_where(spec, settings, show="synth", video_id="vid-001") == 6
    assert io.table_version(spec, settings) == before + 1
    assert io.read(spec, settings).height == 0
    assert not io.delete_partition(spec, settings, method="vector", show="synth",
                                   video_id="vid-001")


_WRITER = textwrap.dedent("""
    import sys
    from storage_schemas import io
    from storage_schemas.core.settings import Settings
    from tests.storage_schemas.factories import valid_rows

    root, n_rows, loops = Settings(data_root=sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    print("STARTED", flush=True)
    for i in range(loops):
        rows = valid_rows("clips", n=n_rows)
        for row in rows:
            row["confidence"] = (i % 100) / 100
        io.write_partition("clips", rows, root, show="synth", video_id="vid-001")
    print("DONE", flush=True)
""")


def _writer(settings: Settings, n_rows: int, loops: int) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, settings.data_root, str(n_rows),
                             str(loops)], cwd=REPO_ROOT, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "STARTED"
    return proc


def test_killed_writer_leaves_a_committed_version(settings: Settings) -> None:
    io.write_partition("clips", valid_rows("clips", n=2), settings,
                       show="synth", video_id="vid-001")
    proc = _writer(settings, n_rows=400, loops=1000)
    try:
        time.sleep(1.5)  # mid-way through some commit
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    # whatever version the kill left is whole: the old 2 rows or one writer's 400, never a mix
    assert io.read("clips", settings).height in (2, 400)
    io.write_partition("clips", valid_rows("clips", n=3), settings,
                       show="synth", video_id="vid-001")
    assert io.read("clips", settings).height == 3


def test_two_writers_of_one_partition_leave_one_partition(settings: Settings) -> None:
    procs = [_writer(settings, n_rows=n, loops=15) for n in (4, 6)]
    for proc in procs:
        assert proc.stdout.readline().strip() == "DONE"
        assert proc.wait(timeout=120) == 0
    frame = io.read("clips", settings)
    assert frame.height in (4, 6)  # the last commit's rows, never both writers' rows
    assert frame["clip_id"].is_unique().all()


def test_filter_on_partition_reads_that_partition(settings: Settings) -> None:
    for video in ("vid-001", "0012", "vid-003"):
        rows = valid_rows("clips", n=2)
        for row in rows:
            row["video_id"] = video
            row["clip_id"] = f"{video}-{row['clip_id']}"
        io.write_partition("clips", rows, settings, show="synth", video_id=video)
    result = io.scan("clips", settings).filter(pl.col("video_id") == "0012").collect()
    assert result.height == 2 and result["video_id"].to_list() == ["0012", "0012"]
    assert result.schema["video_id"] == pl.String  # not inferred as an integer
    assert io.partitions("clips", settings, video_id="0012") == [
        {"show": "synth", "video_id": "0012"}]


@pytest.mark.parametrize("bad", ["../escape", "a/b", "..", ".hidden", "x\ny", "", "a b"])
def test_path_traversal_ids_are_rejected(settings: Settings, bad: str) -> None:
    with pytest.raises(InvalidIdError, match="path component"):
        io.write_partition("clips", valid_rows("clips"), settings, show="synth", video_id=bad)
    assert not any(Path(settings.data_root).parent.glob("escape*"))


def test_empty_table_scans_to_declared_schema(settings: Settings) -> None:
    frame = io.scan("poses", settings).collect()
    assert frame.height == 0
    assert frame.columns == TABLES["poses"].column_names


def test_fingerprint_changes_with_content_and_filters_partitions(settings: Settings) -> None:
    rows = valid_rows("clips")
    io.write_partition("clips", rows, settings, show="synth", video_id="vid-001")
    first = io.fingerprint("clips", settings)
    assert first == io.fingerprint("clips", settings)
    other = [dict(r, video_id="vid-002", clip_id=r["clip_id"] + "b") for r in rows]
    io.write_partition("clips", other, settings, show="synth", video_id="vid-002")
    only_first = io.fingerprint("clips", settings, video_id="vid-001")
    assert io.fingerprint("clips", settings) != first
    rows[0]["confidence"] = 0.5
    io.write_partition("clips", rows, settings, show="synth", video_id="vid-001")
    assert io.fingerprint("clips", settings, video_id="vid-001") != only_first


def test_a_copied_data_root_has_the_same_fingerprints(settings: Settings, tmp_path: Path) -> None:
    io.write_partition("clips", valid_rows("clips"), settings, show="synth", video_id="vid-001")
    copy = tmp_path / "elsewhere"
    shutil.copytree(settings.data_root, copy)
    moved = Settings(data_root=str(copy))
    assert io.fingerprint("clips", moved) == io.fingerprint("clips", settings)
    assert io.read("clips", moved).equals(io.read("clips", settings))


def test_skeleton_tree_matches_the_paper() -> None:
    parent = dict(zip(SKELETON.names, SKELETON.parents, strict=True))
    assert SKELETON.root == "belly"
    assert parent["chest"] == parent["left_hip"] == parent["right_hip"] == "belly"
    assert parent["neck"] == parent["left_shoulder"] == parent["right_shoulder"] == "chest"
    assert parent["head_top"] == "neck"
    assert parent["left_elbow"] == "left_shoulder" and parent["left_wrist"] == "left_elbow"
    assert parent["right_elbow"] == "right_shoulder" and parent["right_wrist"] == "right_elbow"
    assert len(SKELETON) == 12
    mirrored = [SKELETON.names[i] for i in SKELETON.mirror_indices]
    assert mirrored[SKELETON.index("left_wrist")] == "right_wrist"
    assert mirrored[SKELETON.index("neck")] == "neck"


def test_a_table_deleted_from_disk_and_written_anew_is_read_afresh(settings: Settings) -> None:
    """`rm -rf <root>/tables` under a running process: the per-thread DeltaTable it kept must
    not be reused (its log restarts at version 0, which update_incremental cannot see)."""
    spec = TABLES["clips"]
    for n in (3, 4):
        io.write_partition(spec, valid_rows(spec, n), settings, **partition_of(spec))
    shutil.rmtree(Path(settings.data_root) / "tables")
    io.write_partition(spec, valid_rows(spec, 2), settings, **partition_of(spec))
    assert io.read("clips", settings).height == 2


@pytest.mark.parametrize(("column", "value"), [("confidence", "high"), ("clip_id", 5),
                                               ("start_s", [1.0])])
def test_mixed_types_in_row_dicts_name_table_column_and_rows(settings: Settings, column: str,
                                                              value: object) -> None:
    """Before: a bare ArrowTypeError/ArrowInvalid with no table or column."""
    rows = valid_rows("clips")
    rows[-1][column] = value
    with pytest.raises(SchemaError) as info:
        io.write_partition("clips", rows, settings, show="synth", video_id="vid-001")
    message = str(info.value)
    assert message.startswith(f"table clips: column {column!r} holds values of types"), message
    assert f"'row': {len(rows) - 1}" in message and repr(value) in message, message
    assert not (Path(settings.data_root) / "tables" / "clips").exists()
