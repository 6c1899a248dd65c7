"""One writer per table, derived from the code: every call of the table writer, found by AST.

A table written from two stage modules is the bug this guards against (two stages doing a
read-modify-write of the same partition, ordered only by the flow). Other code that must write
a table (the Synth Show's ground-truth mode) calls the owning stage's writer function.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from storage_schemas import TABLES
from tests.helpers import REPO_ROOT

WRITERS = ("write_partition", "delete_partition", "delete_where")
PACKAGES = ("tasks", "flows", "storage_schemas", "models")


def _module_constants(tree: ast.Module) -> dict[str, str]:
    """NAME = "table" or NAME = get_table("table") at module level -> table name."""
    constants: dict[str, str] = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and \
                isinstance(node.targets[0], ast.Name):
            table = _literal_table(node.value, {})
            if table is not None:
                constants[node.targets[0].id] = table
    return constants


def _literal_table(node: ast.expr, constants: dict[str, str]) -> str | None:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.Call) and getattr(node.func, "id", getattr(node.func, "attr", None)) \
            == "get_table" and node.args:
        return _literal_table(node.args[0], constants)
    if isinstance(node, ast.Name):
        return constants.get(node.id)
    return None


def writer_calls(root: Path = REPO_ROOT) -> dict[str, set[str]]:
    """table -> the modules that call the writer on it; unresolvable calls raise."""
    found: dict[str, set[str]] = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            module = ".".join(path.relative_to(root).with_suffix("").parts)
            if module == "storage_schemas.io":
                continue  # the writer itself
            tree = ast.parse(path.read_text(), filename=str(path))
            constants = _module_constants(tree)
            for node in ast.walk(tree):
                if not isinstance(node, ast.Call):
                    continue
                name = getattr(node.func, "attr", getattr(node.func, "id", None))
                if name not in WRITERS:
                    continue
                table = _literal_table(node.args[0], constants) if node.args else None
                if table is None:
                    raise AssertionError(
                        f"{path.relative_to(root)}:{node.lineno}: {name}(...) on a table this "
                        "test cannot name; pass a literal or a module-level get_table(...)")
                found.setdefault(table, set()).add(module)
    return found


def test_every_table_has_exactly_one_writing_module() -> None:
    calls = writer_calls()
    unknown = sorted(set(calls) - set(TABLES))
    assert not unknown, f"writes to undeclared tables {unknown}"
    several = {t: sorted(m) for t, m in calls.items() if len(m) > 1}
    assert not several, f"tables written by more than one module: {several}"
    assert set(calls) == set(TABLES), f"tables nobody writes: {sorted(set(TABLES) - set(calls))}"


def test_the_scan_finds_a_second_writer(tmp_path: Path) -> None:
    """The check is not vacuous: a module that also writes `clips` is reported."""
    for package in PACKAGES:
        (tmp_path / package).mkdir()
    (tmp_path / "tasks" / "a.py").write_text(
        'from storage_schemas import io\nio.write_partition("clips", [], None)\n')
    (tmp_path / "tasks" / "b.py").write_text(
        'from storage_schemas import get_table, io\nCLIPS = get_table("clips")\n'
        'def f(s):\n    io.delete_partition(CLIPS, s, show="x", video_id="y")\n')
    assert writer_calls(tmp_path) == {"clips": {"tasks.a", "tasks.b"}}
    (tmp_path / "tasks" / "c.py").write_text(
        'from storage_schemas import io\ndef f(t):\n    io.write_partition(t, [], None)\n')
    with pytest.raises(AssertionError, match="cannot name"):
        writer_calls(tmp_path)
