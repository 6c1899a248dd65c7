"""A real headless browser for the report tests: Chromium from the npm package
`@sparticuz/chromium`, driven by `puppeteer-core` (versions pinned in package.json here).

`check_page(url)` installs the two packages on first use into `$GESTUREBOT_CACHE/browser`
(default ~/.cache/gesturebot/browser; `npm install` from the npm registry, ~70 MB), so a clean
clone needs only node and npm; it skips the test with the reason when they are missing or the
install fails.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

HERE = Path(__file__).resolve().parent


def browser_dir() -> Path:
    cache = Path(os.environ.get("GESTUREBOT_CACHE", Path.home() / ".cache" / "gesturebot"))
    return cache / "browser"


def ensure_browser() -> Path:
    """The folder with node_modules for check_page.mjs (installed once; pinned versions)."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.skip("node and npm are needed for the headless-browser check (apt install npm)")
    folder = browser_dir()
    wanted = (HERE / "package.json").read_text()
    installed = folder / "node_modules" / "puppeteer-core"
    if not installed.is_dir() or (folder / "package.json").read_text() != wanted:
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "package.json").write_text(wanted)
        done = subprocess.run([npm, "install", "--no-audit", "--no-fund", "--loglevel=error"],
                              cwd=folder, capture_output=True, text=True, timeout=900)
        if done.returncode != 0:
            pytest.skip(f"npm install of the headless browser failed: {done.stderr[-500:]}")
    shutil.copy(HERE / "check_page.mjs", folder / "check_page.mjs")
    return folder


def check_page(url: str) -> dict[str, Any]:
    """Load `url` in headless Chromium; what the page did (see check_page.mjs)."""
    folder = ensure_browser()
    done = subprocess.run(["node", "check_page.mjs", url], cwd=folder, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])
