"""The live page in a real headless Chromium (npm puppeteer-core + @sparticuz/chromium)."""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from tasks.serve.app import ServiceConfig, create_app
from tests.tasks.serve.test_app import Service, models

PACKAGES = {"@sparticuz/chromium": "^153.0.0", "puppeteer-core": "^25.16.0"}
SCRIPT = Path(__file__).with_name("live_page.mjs")


def browser_folder() -> Path:
    """A folder with the npm packages, installed on first use into the gesturebot cache."""
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("node/npm not installed: the headless-browser test needs them")
    cache = Path(os.environ.get("GESTUREBOT_CACHE", Path.home() / ".cache" / "gesturebot"))
    folder = cache / "browser"
    folder.mkdir(parents=True, exist_ok=True)
    with (folder / ".lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one npm install at a time
        if not all((folder / "node_modules" / name).is_dir() for name in PACKAGES):
            package = folder / "package.json"
            if not package.exists():
                package.write_text(json.dumps({"name": "gesturebot-browser-check",
                                               "private": True, "type": "module",
                                               "dependencies": PACKAGES}, indent=2))
            result = subprocess.run(["npm", "install", "--no-audit", "--no-fund"], cwd=folder,
                                    capture_output=True, text=True, timeout=600)
            if result.returncode != 0:
                pytest.skip(f"npm could not install {sorted(PACKAGES)} (offline registry?): "
                            f"{result.stderr[-500:]}")
        shutil.copy(SCRIPT, folder / SCRIPT.name)
    return folder


@pytest.mark.slow
def test_the_live_page_connects_animates_and_logs_no_errors():
    folder = browser_folder()
    service = Service(create_app(models(), ServiceConfig()))
    try:
        result = subprocess.run(["node", SCRIPT.name, f"{service.http}/"], cwd=folder,
                                capture_output=True, text=True, timeout=300)
    finally:
        service.stop()
    assert result.returncode == 0, result.stderr[-3000:]
    page = json.loads(result.stdout.strip().splitlines()[-1])
    assert page["status"] == 200
    assert page["consoleErrors"] == [] and page["pageErrors"] == [] and page["failed"] == []
    state = page["state"]
    assert state["steps"] >= 25 and state["errors"] == 0 and state["closed"] is None
    assert set(state["modes"]) >= {"speaking"} and state["keys"] > 0
    assert state["drawn"] > 0 and page["canvasChanged"]
