"""The README's reliability table names tests that exist: every `path` and `::function` in its
last column is a real file and a real test function in it (the file named last before it)."""

from __future__ import annotations

import re

from tests.helpers import REPO_ROOT


def _rows() -> list[str]:
    text = (REPO_ROOT / "README.md").read_text()
    section = text.split("## Reliability: hostile input and interrupted runs", 1)[1]
    section = section.split("\n## ", 1)[0]
    return [line for line in section.splitlines()
            if line.startswith("| ") and not line.startswith(("| attack", "| ---"))]


def test_every_row_names_an_existing_test_file_and_functions() -> None:
    rows = _rows()
    assert len(rows) >= 20
    current = None
    for row in rows:
        cell = row.rstrip(" |").rsplit(" | ", 1)[1]
        names = re.findall(r"`([^`]+)`", cell)
        assert names, row
        for name in names:
            path, _, function = name.partition("::")
            if path:
                current = REPO_ROOT / path
                assert current.is_file(), (path, row)
            assert current is not None, row
            if function:
                assert re.search(rf"^def {re.escape(function)}\(", current.read_text(),
                                 re.MULTILINE), (name, current, row)
