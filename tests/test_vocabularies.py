"""Vocabularies, id formats, folder names and table rows are spelled once, in storage_schemas.

The roles, kinds, methods, learning targets and splits live in `storage_schemas.core.vocab`, the
id formats in `storage_schemas.core.ids`, the data-root folders in `storage_schemas.layout`.
This test reads every module of the project (ast, no import) and fails on a copy: a tuple or
dict that retypes a vocabulary, a comparison with a vocabulary word written as a string, an
f-string that spells a clip or sample id, a string naming a data-root folder, a dict that types a
table's row by hand instead of building it from the declaration (`TableSpec.row`).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from storage_schemas import TABLES, layout
from storage_schemas.core import ids, vocab
from tests.helpers import REPO_ROOT

PACKAGES = ("flows", "tasks", "storage_schemas", "models")
VOCAB_MODULE = "storage_schemas/core/vocab.py"
IDS_MODULE = "storage_schemas/core/ids.py"
LAYOUT_MODULE = "storage_schemas/layout.py"

# name -> words of every vocabulary tuple (ROLES, KINDS, METHODS, SPLITS, ...)
VOCABULARIES: dict[str, frozenset[str]] = {
    name: frozenset(value) for name, value in vars(vocab).items()
    if name.isupper() and isinstance(value, tuple) and value
    and all(isinstance(v, str) for v in value)}
# the constant names of the vocabulary module (HOST, GUEST, LISTENING, ...) -> their word
WORD_NAMES: dict[str, str] = {name: value for name, value in vars(vocab).items()
                              if name.isupper() and isinstance(value, str)}
WORDS = frozenset(WORD_NAMES.values())
# Data-root folders distinctive enough that a string equal to one is a retyped folder name.
FOLDERS = frozenset({layout.WORD_VECTORS_DIR, layout.SYNTHESIS_DIR, layout.CHECKPOINTS_DIR,
                     layout.PREFECT_RESULTS_DIR, layout.REPORTS_DIR, layout.LOCKS_DIR})
# A dict literal with at least this many keys, `show` among them, all columns of one table, is
# a row of that table typed by hand: build it with `TableSpec.row(...)` from the declaration.
ROW_KEYS = 4
# (text before the number, format spec) of each id format in storage_schemas.core.ids
ID_FORMATS = (("-c", "04d"), ("-f", "06d"))


def _project_files() -> list[Path]:
    return sorted(p for package in PACKAGES for p in (REPO_ROOT / package).rglob("*.py"))


def _rel(path: Path) -> str:
    return path.relative_to(REPO_ROOT).as_posix()


def _word(node: ast.AST) -> tuple[str, bool] | None:
    """(vocabulary word, written as a literal) for a string constant or a vocab constant name."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in WORDS:
        return node.value, True
    name = node.id if isinstance(node, ast.Name) else \
        node.attr if isinstance(node, ast.Attribute) else None
    if name in WORD_NAMES:
        return WORD_NAMES[name], False
    return None


def _retypes_vocabulary(elements: list[ast.AST]) -> str | None:
    """The vocabulary that a tuple's elements or a dict's keys spell out with a literal."""
    found = [w for w in map(_word, elements) if w is not None]
    if not any(literal for _, literal in found):
        return None
    words = {w for w, _ in found}
    for name, vocabulary in VOCABULARIES.items():
        if len(words & vocabulary) >= 2:
            return name
    return None


def _hand_typed_row(node: ast.Dict) -> str | None:
    keys = [k.value for k in node.keys if isinstance(k, ast.Constant) and isinstance(k.value, str)]
    if len(keys) < ROW_KEYS or len(keys) != len(node.keys) or "show" not in keys:
        return None
    return next((name for name, spec in TABLES.items() if set(keys) <= set(spec.column_names)),
                None)


def _id_format(node: ast.JoinedStr) -> str | None:
    for before, value in zip(node.values, node.values[1:], strict=False):
        if isinstance(before, ast.Constant) and isinstance(value, ast.FormattedValue) \
                and isinstance(value.format_spec, ast.JoinedStr):
            spec = "".join(str(v.value) for v in value.format_spec.values
                           if isinstance(v, ast.Constant))
            for prefix, wanted in ID_FORMATS:
                if str(before.value).endswith(prefix) and spec == wanted:
                    return f"{prefix}{{...:{wanted}}}"
    return None


def retyped(path: Path) -> list[str]:
    """Every place in one module that spells a vocabulary, id format or folder name itself."""
    rel = _rel(path)
    tree = ast.parse(path.read_text(), filename=rel)
    found: list[str] = []
    for node in ast.walk(tree):
        where = f"{rel}:{getattr(node, 'lineno', '?')}"
        if rel != VOCAB_MODULE:
            if isinstance(node, ast.Tuple | ast.List | ast.Set) and \
                    (name := _retypes_vocabulary(node.elts)):
                found.append(f"{where}: a literal copy of vocab.{name}")
            elif isinstance(node, ast.Dict) and \
                    (name := _retypes_vocabulary([k for k in node.keys if k is not None])):
                found.append(f"{where}: dict keys retype vocab.{name}")
            elif isinstance(node, ast.Compare):
                for side in (node.left, *node.comparators):
                    word = _word(side)
                    if word is not None and word[1]:
                        found.append(f"{where}: compares with {word[0]!r}; import it from "
                                     "storage_schemas.core.vocab")
        if isinstance(node, ast.Dict) and (table := _hand_typed_row(node)):
            found.append(f"{where}: a {table} row typed as a dict; build it with "
                         f"get_table({table!r}).row(...)")
        # A default value: models/ may not import storage_schemas (pure torch), so its configs
        # name their own labels; everywhere else a default is the vocabulary's constant.
        if rel != VOCAB_MODULE and not rel.startswith("models/"):
            defaults = [*node.args.defaults, *node.args.kw_defaults] \
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) else \
                [node.value] if isinstance(node, ast.AnnAssign) and node.value else []
            for value in defaults:
                word = _word(value) if value is not None else None
                if word is not None and word[1]:
                    found.append(f"{where}: default {word[0]!r}; use the storage_schemas."
                                 "core.vocab constant")
        if rel != IDS_MODULE and isinstance(node, ast.JoinedStr) and (spelled := _id_format(node)):
            found.append(f"{where}: spells the id format {spelled}; use storage_schemas.core.ids")
        if rel != LAYOUT_MODULE and isinstance(node, ast.Constant) and node.value in FOLDERS:
            found.append(f"{where}: folder name {node.value!r}; use its storage_schemas.layout "
                         "constant")
    return found


def test_no_module_retypes_a_vocabulary_an_id_format_or_a_folder_name() -> None:
    found = [line for path in _project_files() for line in retyped(path)]
    assert not found, "\n".join(found)


@pytest.mark.parametrize(("source", "expected"), [
    ("ROLES = ('host', 'guest')", "a literal copy of vocab.ROLES"),
    ("x = [HOST, 'guest']", "a literal copy of vocab.ROLES"),
    ("if kind == 'listening': pass", "compares with 'listening'"),
    ("ok = split != 'train'", "compares with 'train'"),
    ("colours = {'speaking': 1, 'listening': 2}", "dict keys retype vocab.KINDS"),
    ("methods = {'individual', 'global', 'vector'}", "a literal copy of vocab.METHODS"),
    ("cid = f'{video}-c{i:04d}'", "spells the id format -c{...:04d}"),
    ("sid = f'{clip}-f{start:06d}'", "spells the id format -f{...:06d}"),
    ("folder = root / 'word2vec'", "folder name 'word2vec'"),
    ("out = settings.local_path('synthesis', name)", "folder name 'synthesis'"),
    ("row = {'show': s, 'video_id': v, 'clip_id': c, 'word_index': 0, 'word': w}",
     "a words row typed as a dict"),
    ("def scene(method: str = 'vector'): pass", "default 'vector'"),
    ("class C:\n    kind: str = 'speaking'", "default 'speaking'"),
])
def test_the_scan_finds_each_kind_of_copy(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                          source: str, expected: str) -> None:
    monkeypatch.setattr(f"{__name__}.REPO_ROOT", tmp_path)
    module = tmp_path / "tasks" / "copy.py"
    module.parent.mkdir()
    module.write_text(source + "\n")
    found = retyped(module)
    assert any(expected in line for line in found), found


@pytest.mark.parametrize("source", [
    "kinds = (LISTENING, SPEAKING)",  # imported names are the point
    "if kind == vocab.LISTENING: pass",
    "server = {'host': '127.0.0.1', 'port': 0}",  # one word alone is not a vocabulary
    "name = f'{video}-c{i:03d}'",
    "@flow(name='train')\ndef f(): pass",  # a word as a name, not a comparison
    "meta = {'show': s, 'config': c, 'code': v, 'videos': vs}",  # not a table's columns
])
def test_the_scan_leaves_imported_and_unrelated_uses_alone(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, source: str) -> None:
    monkeypatch.setattr(f"{__name__}.REPO_ROOT", tmp_path)
    module = tmp_path / "tasks" / "fine.py"
    module.parent.mkdir()
    module.write_text(source + "\n")
    assert retyped(module) == []


def test_the_definitions_themselves_are_what_the_scan_compares_with() -> None:
    assert VOCABULARIES["ROLES"] == {vocab.HOST, vocab.GUEST}
    assert {"KINDS", "METHODS", "SPLITS", "LEARNING_TARGETS", "SPEAKERS"} <= set(VOCABULARIES)
    assert ids.clip_id("v", 7) == "v-c0007" and ids.sample_id("v-c0007", 250) == "v-c0007-f000250"
