"""The project's own documents stand alone: docs/ is linked from the README, every relative link
resolves inside the repository, and no code, README or doc refers to files outside it or cites
a project issue instead of the paper."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.helpers import REPO_ROOT

PACKAGES = ("flows", "tasks", "storage_schemas", "models")
TOP_FILES = ("README.md", "Makefile", "Dockerfile", "pyproject.toml")
TEXT_SUFFIXES = {".py", ".md", ".toml", ".yaml", ".yml", ".html", ".sql", ".txt", ".mjs", ""}
# Files outside the repository: private notes, the neighbouring checkout of fixtures, a machine.
OUTSIDE = re.compile(r"DESIGN\.md|STYLE\.md|\.\./shared|/work/")
# A citation of a project issue ("issue 6", "(issue #14)", "the issue"); an upstream project's
# issue tracker may be cited by name (e.g. "yt-dlp issue #15012", the library's own record).
ISSUE = re.compile(r"(?i)\bthe issue\b|\bissues?\s+#?\d+")
UPSTREAM = ("yt-dlp", "prefect", "mlflow", "mediapipe", "torch", "deltalake", "delta-rs",
            "polars", "duckdb", "gensim", "pyav", "ffmpeg")
LINK = re.compile(r"\]\(([^)\s]+)\)")


def _project_texts() -> list[Path]:
    """Code, README, docs and deployment files (tests may name where fixtures live)."""
    found = [REPO_ROOT / name for name in TOP_FILES]
    for folder in (*PACKAGES, "docs", "infra"):
        found += [p for p in (REPO_ROOT / folder).rglob("*") if p.is_file()
                  and p.suffix in TEXT_SUFFIXES and "__pycache__" not in p.parts]
    return sorted(found)


def _lines(path: Path) -> list[tuple[int, str]]:
    return list(enumerate(path.read_text(errors="replace").splitlines(), start=1))


def outside_references(path: Path) -> list[str]:
    return [f"{path.relative_to(REPO_ROOT)}:{n}: {m.group(0)}" for n, line in _lines(path)
            for m in OUTSIDE.finditer(line)]


def issue_citations(path: Path) -> list[str]:
    found = []
    for n, line in _lines(path):
        for m in ISSUE.finditer(line):
            before = line[max(0, m.start() - 20):m.start()].lower()
            if not any(name in before for name in UPSTREAM):
                found.append(f"{path.relative_to(REPO_ROOT)}:{n}: {m.group(0)}")
    return found


def test_no_code_readme_or_doc_refers_to_files_outside_the_repository() -> None:
    found = [line for path in _project_texts() for line in outside_references(path)]
    assert not found, "\n".join(found)


def test_docstrings_comments_and_docs_cite_the_paper_never_a_project_issue() -> None:
    found = [line for path in _project_texts() for line in issue_citations(path)]
    assert not found, "\n".join(found)


@pytest.mark.parametrize(("text", "outside", "issue"), [
    ("# see DESIGN.md for why", True, False),
    ('"""Rules from ../shared/STYLE.md."""', True, False),
    ("path = '/work/shared/fixtures/a.mp4'", True, False),
    ("# as issue 6 asks", False, True),
    ('"""Fixes (issue #14)."""', False, True),
    ("# what the issue wants", False, True),
    ("# YouTube support (yt-dlp issue #15012)", False, False),
    ("# the paper, IV-E: global min/max over the training split", False, False),
])
def test_the_scans_tell_a_reference_from_a_citation(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch, text: str,
                                                    outside: bool, issue: bool) -> None:
    monkeypatch.setattr(f"{__name__}.REPO_ROOT", tmp_path)
    path = tmp_path / "module.py"
    path.write_text(text + "\n")
    assert bool(outside_references(path)) is outside
    assert bool(issue_citations(path)) is issue


def test_every_doc_is_linked_from_the_readme_and_every_relative_link_resolves() -> None:
    readme = (REPO_ROOT / "README.md").read_text()
    docs = sorted((REPO_ROOT / "docs").glob("*.md"))
    assert docs, "docs/ has no documents"
    unlinked = [d.name for d in docs if f"](docs/{d.name}" not in readme]
    assert not unlinked, f"docs not linked from README.md: {unlinked}"
    broken = []
    for page in [REPO_ROOT / "README.md", *docs]:
        for n, line in _lines(page):
            for target in LINK.findall(line):
                if re.match(r"[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
                    continue  # a web address, mail link or an anchor in the same page
                resolved = (page.parent / target.split("#", 1)[0]).resolve()
                if not resolved.exists() or REPO_ROOT.resolve() not in resolved.parents:
                    broken.append(f"{page.relative_to(REPO_ROOT)}:{n}: {target}")
    assert not broken, "\n".join(broken)


def test_the_architecture_doc_names_every_package_of_tasks() -> None:
    text = (REPO_ROOT / "docs" / "architecture.md").read_text()
    packages = sorted(p.name for p in (REPO_ROOT / "tasks").iterdir()
                      if (p / "__init__.py").is_file())
    missing = [p for p in packages if f"tasks/{p}" not in text]
    assert not missing, f"docs/architecture.md does not place tasks/{missing} in its layers"
