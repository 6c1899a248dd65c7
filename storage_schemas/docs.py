"""Every table's and view's columns with their meaning and unit, rendered from the declarations.

One source, two outputs: docs/tables.md (committed, regenerated with
`python -m storage_schemas.docs --write`; a test fails when it is stale) and
`gesturebot tables --columns`. Nothing here is typed twice: names, types, units, allowed values
and bounds all come from `storage_schemas/<table>.py` and `storage_schemas/views.py`.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

from storage_schemas import TABLES
from storage_schemas.core.skeleton import SKELETON
from storage_schemas.table import Column
from storage_schemas.views import VIEW_SPECS

DOC_PATH = Path(__file__).resolve().parents[1] / "docs" / "tables.md"


@dataclass(frozen=True)
class ColumnDoc:
    """One documented column of a table or view, flattened for printing."""

    relation: str
    name: str
    type: str
    unit: str
    nullable: bool
    meaning: str


def type_name(column: Column) -> str:
    return str(column.type).replace("fixed_size_list<item: ", "list<").replace("list<item: ",
                                                                                "list<")


def _meaning(column: Column) -> str:
    parts = [column.doc]
    if column.choices is not None and not all(c in column.doc for c in column.choices):
        parts.append(f"one of {', '.join(column.choices)}")
    if column.bounds is not None:
        lo, hi = column.bounds
        if lo is not None and hi is not None:
            parts.append(f"in [{lo}, {hi}]")
        elif lo is not None:
            parts.append(f">= {lo}")
        elif hi is not None:
            parts.append(f"<= {hi}")
    return "; ".join(p for p in parts if p)


def column_docs(relation: str | None = None) -> list[ColumnDoc]:
    """Every declared column (of one table or view, or of all), in declared order."""
    relations = {**{n: s.columns for n, s in TABLES.items()},
                 **{n: v.columns for n, v in VIEW_SPECS.items()}}
    if relation is not None:
        if relation not in relations:
            raise KeyError(f"unknown table or view {relation!r}; known: {', '.join(relations)}")
        relations = {relation: relations[relation]}
    return [ColumnDoc(name, c.name, type_name(c), c.unit or "", c.nullable, _meaning(c))
            for name, columns in relations.items() for c in columns]


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _rows(relation: str) -> list[str]:
    lines = ["| column | type | unit | null | meaning |", "|---|---|---|---|---|"]
    lines += [f"| `{d.name}` | {_cell(d.type)} | {_cell(d.unit)} | {'yes' if d.nullable else ''} "
              f"| {_cell(d.meaning)} |" for d in column_docs(relation)]
    return lines


def tables_markdown() -> str:
    """docs/tables.md: every table and view, one section each."""
    lines = [
        "# Tables and views",
        "",
        "Generated from the declarations in `storage_schemas/` by "
        "`python -m storage_schemas.docs --write`",
        "(a test fails when this file is stale); `gesturebot tables --columns` prints the same.",
        "Every table is a Delta Lake table under `<data root>/tables/<table>/`; views are",
        "derived at read time and queried by name like tables (`gesturebot query`).",
        "",
        "Units: `s` seconds from the start of the video; `frames` 25 fps frame indices or "
        "counts;",
        "`m` metres in the paper's frame (hip-centred, z up); `image fraction` pixel / image "
        "size;",
        "`0-1` a fraction or probability; `dimensionless` normalised features (paper IV-E); "
        "`-` not",
        "a quantity (ids, labels, flags, paths, text).",
        "",
        "Packed keypoint arrays (`keypoints_3d`, `keypoints_2d`, `visibility`, `features`) are "
        "row-major",
        "(keypoint, coordinate) in the skeleton's order: "
        + ", ".join(f"{i} `{n}`" for i, n in enumerate(SKELETON.names)) + ".",
        "The views `pose_keypoints` and `pose_features` give every keypoint by name.",
        "",
    ]
    for name, spec in TABLES.items():
        partitions = ", ".join(spec.partition_by) or "-"
        lines += [f"## `{name}` (table)", "", spec.doc, "",
                  f"Key: {', '.join(spec.primary_key)}. Partitioned by: {partitions}.", "",
                  *_rows(name), ""]
    for name, view in VIEW_SPECS.items():
        lines += [f"## `{name}` (view)", "", view.doc, "", *_rows(name), ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help=f"write {DOC_PATH}")
    args = parser.parse_args(argv)
    text = tables_markdown()
    if args.write:
        DOC_PATH.write_text(text)
        print(f"wrote {DOC_PATH}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
