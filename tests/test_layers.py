"""The layer rules hold, and `lint-imports` (run by `make lint`) fails when one is broken."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from tests.helpers import REPO_ROOT

PACKAGES = ("flows", "tasks", "storage_schemas", "models")
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def _copy_project(tmp_path: Path) -> Path:
    for package in PACKAGES:
        shutil.copytree(REPO_ROOT / package, tmp_path / package,
                        ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO_ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    return tmp_path


def _lint(root: Path) -> subprocess.CompletedProcess[str]:
    # PYTHONPATH first: the copy shadows the editable install (its finder comes after sys.path).
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run([str(LINT_IMPORTS), "--no-cache"], cwd=root, env=env,
                          capture_output=True, text=True, timeout=300)


def _add_import(path: Path, statement: str) -> None:
    text = path.read_text()
    marker = "from __future__ import annotations\n"
    assert marker in text, f"{path} has no __future__ import to insert after"
    path.write_text(text.replace(marker, marker + statement + "\n", 1))


def test_the_project_keeps_every_contract(tmp_path: Path) -> None:
    result = _lint(_copy_project(tmp_path))
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout


@pytest.mark.parametrize(("module", "statement", "contract"), [
    ("models/losses.py", "import storage_schemas.core.skeleton  # noqa",
     "models is pure torch"),
    ("storage_schemas/io.py", "import tasks.core.caching  # noqa",
     "storage_schemas imports no tasks or flows"),
    ("storage_schemas/core/errors.py", "import storage_schemas.table  # noqa",
     "storage_schemas.core is the leaf"),
    ("tasks/gesture/normalize.py", "import tasks.learning.samples  # noqa",
     "tasks/ is layered as the pipeline"),
    ("tasks/audio/speakers/stage.py", "import flows.runtime  # noqa",
     "tasks imports no flows"),
])
def test_a_forbidden_import_breaks_its_contract(tmp_path: Path, module: str, statement: str,
                                                contract: str) -> None:
    root = _copy_project(tmp_path)
    _add_import(root / module, statement)
    result = _lint(root)
    assert result.returncode != 0, result.stdout
    broken = [line for line in result.stdout.splitlines() if "BROKEN" in line]
    assert any(contract in line for line in broken), result.stdout


def test_a_cycle_inside_tasks_breaks_the_acyclic_contract(tmp_path: Path) -> None:
    root = _copy_project(tmp_path)
    # audio and pose sit side by side; each importing the other is a cycle between siblings
    _add_import(root / "tasks/audio/decode.py", "import tasks.pose.decode  # noqa")
    _add_import(root / "tasks/pose/filters.py", "import tasks.audio.decode  # noqa")
    result = _lint(root)
    assert result.returncode != 0
    assert "no import cycles" in "\n".join(
        line for line in result.stdout.splitlines() if "BROKEN" in line), result.stdout


def test_the_leaf_contract_forbids_every_other_module_of_storage_schemas() -> None:
    """A new table module is kept out of storage_schemas.core only if the contract names it."""
    config = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    leaf = next(c for c in config["contracts"] if c["source_modules"] == ["storage_schemas.core"])
    modules = {f"storage_schemas.{p.stem}" for p in (REPO_ROOT / "storage_schemas").glob("*.py")
               if p.stem != "__init__"}
    modules |= {f"storage_schemas.{p.name}" for p in (REPO_ROOT / "storage_schemas").iterdir()
                if (p / "__init__.py").is_file() and p.name != "core"}
    missing = sorted(modules - set(leaf["forbidden_modules"]))
    assert not missing, f"add {missing} to the leaf contract's forbidden_modules in pyproject.toml"


def import_cycles(imports: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles of a module graph: its strongly connected parts of two or more modules
    (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    for root in sorted(imports):
        if root in index:
            continue
        work = [(root, iter(sorted(imports.get(root, ()))))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            module, targets = work[-1]
            target = next(targets, None)
            if target is not None:
                if target not in index:
                    index[target] = low[target] = len(index)
                    stack.append(target)
                    on_stack.add(target)
                    work.append((target, iter(sorted(imports.get(target, ())))))
                elif target in on_stack:
                    low[module] = min(low[module], index[target])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[module])
            if low[module] == index[module]:
                part = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    part.append(member)
                    if member == module:
                        break
                if len(part) > 1:
                    cycles.append(sorted(part))
    return cycles


def test_the_whole_import_graph_has_no_cycle() -> None:
    """Not only between the packages of tasks/ (the acyclic contract): no module of the project
    imports, directly or through others, a module that imports it back."""
    import grimp

    graph = grimp.build_graph(*PACKAGES, cache_dir=None)
    imports = {m: graph.find_modules_directly_imported_by(m) for m in graph.modules}
    assert import_cycles(imports) == []
    assert import_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert import_cycles({"a": {"b"}, "b": set()}) == []
