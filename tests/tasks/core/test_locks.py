"""One build of a show at a time: the second waits, or refuses naming the holder (real Prefect
concurrency limit, real lock file)."""

from __future__ import annotations

import threading
import time

import pytest

from storage_schemas.core.settings import Settings
from tasks.core.locks import ShowBusy, lock_path, show_build_slot


def test_a_second_build_of_the_show_waits_then_refuses_naming_the_holder(
        prefect_harness, settings: Settings) -> None:
    held = threading.Event()
    release = threading.Event()

    def first() -> None:
        with show_build_slot(settings, "tiny"):
            held.set()
            release.wait(30)

    thread = threading.Thread(target=first)
    thread.start()
    try:
        assert held.wait(60)
        started = time.monotonic()
        with pytest.raises(ShowBusy, match=r"another build holds .*build-tiny.lock \(pid \d+"), \
                show_build_slot(settings, "tiny", wait_s=1.0):
            pass
        assert time.monotonic() - started >= 1.0  # it waited before refusing
        with show_build_slot(settings, "other-show", wait_s=1.0):  # other shows are free
            pass
    finally:
        release.set()
        thread.join(30)
    with show_build_slot(settings, "tiny", wait_s=5.0):  # released: the next build goes on
        assert lock_path(settings, "tiny").read_text()
    assert lock_path(settings, "tiny").read_text() == ""
