"""Test helpers shared by every test module."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_FIXTURES = REPO_ROOT.parent / "shared" / "fixtures"


def shared_fixture(name: str) -> Path:
    """Path of a real media file in ../shared/fixtures; skips the test when it is absent."""
    path = SHARED_FIXTURES / name
    if not path.exists():
        pytest.skip(
            f"real fixture {name} not found at {path}: clone the project beside ../shared "
            "(see ../shared/fixtures/README.md) to run this test"
        )
    return path
