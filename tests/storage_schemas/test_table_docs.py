"""Every column of every table and view says what it means and in which unit; docs/tables.md is
generated from those declarations and is never stale; each view builds exactly its declared
columns."""

from __future__ import annotations

import polars as pl
import pytest

from storage_schemas import TABLES, docs, io
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import SKELETON
from storage_schemas.views import VIEW_SPECS
from tests.storage_schemas.factories import partition_of, valid_rows

RELATIONS = {**{n: s.columns for n, s in TABLES.items()},
             **{n: v.columns for n, v in VIEW_SPECS.items()}}


@pytest.mark.parametrize("relation", sorted(RELATIONS))
def test_every_column_has_a_meaning_and_a_unit(relation: str) -> None:
    undocumented = [c.name for c in RELATIONS[relation] if not c.doc.strip()]
    no_unit = [c.name for c in RELATIONS[relation] if not (c.unit or "").strip()]
    assert not undocumented, f"{relation}: columns without doc= {undocumented}"
    assert not no_unit, (f"{relation}: columns without unit= {no_unit} (use NO_UNIT for ids, "
                         "labels, flags and text)")


def test_docs_tables_md_is_generated_from_the_declarations() -> None:
    assert docs.DOC_PATH.read_text() == docs.tables_markdown(), (
        "docs/tables.md is stale: run `.venv/bin/python -m storage_schemas.docs --write`")


def test_docs_name_every_column_and_the_keypoint_order() -> None:
    text = docs.tables_markdown()
    for relation, columns in RELATIONS.items():
        section = text.split(f"## `{relation}` ")[1].split("\n## ")[0]
        for column in columns:
            assert f"| `{column.name}` |" in section, (relation, column.name)
    assert "9 `right_wrist`" in text
    assert SKELETON.index("right_wrist") == 9


def _fill(settings: Settings) -> None:
    for name, spec in TABLES.items():
        io.write_partition(name, valid_rows(spec, n=4), settings, **partition_of(spec))


@pytest.mark.parametrize("view", sorted(VIEW_SPECS))
def test_each_view_builds_its_declared_columns(view: str, settings: Settings) -> None:
    spec = VIEW_SPECS[view]
    declared = [c.name for c in spec.columns]
    assert spec.build(settings).collect_schema().names() == declared  # empty root
    _fill(settings)
    assert spec.build(settings).collect().columns == declared


def _distinct(rows: list[dict], column: str, size: int, scale: float,
              offset: float = 0.0) -> list[dict]:
    """Every element different, so a wrong index in a view cannot pass."""
    return [{**row, column: [offset + scale * (100 * r + k) for k in range(size)]}
            for r, row in enumerate(rows)]


def test_named_keypoints_are_the_packed_values(settings: Settings) -> None:
    poses = valid_rows(TABLES["poses"], n=3)
    poses = _distinct(poses, "keypoints_3d", 36, 1.0)
    poses = _distinct(poses, "keypoints_2d", 24, 1.0, offset=50.0)
    poses = _distinct(poses, "visibility", 12, 0.001, offset=0.5)
    io.write_partition("poses", poses, settings, **partition_of(TABLES["poses"]))
    normalized = _distinct(valid_rows(TABLES["poses_normalized"], n=3), "features", 36, 0.01)
    io.write_partition("poses_normalized", normalized, settings,
                       **partition_of(TABLES["poses_normalized"]))

    stored = io.scan("poses", settings).sort("clip_id").collect()
    named = VIEW_SPECS["pose_keypoints"].build(settings).sort("clip_id").collect()
    i = SKELETON.index("right_wrist")
    assert named["right_wrist_z"].to_list() == pytest.approx(
        [k[3 * i + 2] for k in stored["keypoints_3d"].to_list()])
    assert named["right_wrist_v"].to_list() == pytest.approx(
        [k[2 * i + 1] for k in stored["keypoints_2d"].to_list()])
    assert named["right_wrist_visibility"].to_list() == pytest.approx(
        [k[i] for k in stored["visibility"].to_list()])
    assert len(set(named.row(0)[-72:])) == 72  # no two named columns read the same element

    features = io.scan("poses_normalized", settings).sort("clip_id").collect()
    by_name = VIEW_SPECS["pose_features"].build(settings).sort("clip_id").collect()
    j = SKELETON.index("head_top")
    assert by_name["head_top_x"].to_list() == pytest.approx(
        [f[3 * j] for f in features["features"].to_list()])
    assert by_name.schema["head_top_x"] == pl.Float32
