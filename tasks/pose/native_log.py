"""Keep MediaPipe's and LiteRT's start-up chatter out of the build's output.

Every PoseLandmarker the pose stage opens (one per clip, paper IV-B) makes the C++ libraries
write ~45 lines straight to file descriptor 2: "Sparsity tensors may not yet be fully
supported" once per sparse tensor, accelerator registration, buffer alignment notes. They are
not errors, no environment variable silences them (TF_CPP_MIN_LOG_LEVEL and GLOG_minloglevel
were tried), and they made up 294 of 367 lines of a build's output. `filtered_native_stderr`
sends fd 2 to a temporary file while the landmarker runs, then writes back every line that is
not one of the known `NOISE` messages, so real warnings and errors still reach the log.

Concurrent users in one process (Prefect runs videos in threads) share one redirection: the
first to enter starts it, the last to leave replays and restores. Set
`GESTUREBOT_NATIVE_LOG=all` to see everything.
"""

from __future__ import annotations

import logging
import os
import re
import sys
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import IO

from storage_schemas.core.settings import env

log = logging.getLogger(__name__)

# Informational messages of MediaPipe / LiteRT / TFLite at model load and first inference.
NOISE: tuple[re.Pattern[bytes], ...] = tuple(re.compile(p) for p in (
    rb"Sparsity tensors may not yet be fully supported",
    rb"Creating LiteRT environment",
    rb"RegisterAccelerator|DestroyAccelerator",
    rb"XNNPACK CPU accelerator registered",
    rb"Created TensorFlow Lite XNNPACK delegate",
    rb"Flatbuffer model initialized directly",
    rb"has an unaligned buffer",
    rb"memory is not aligned according to LiteRt",
    rb"Logging before InitGoogle\(\) is written to STDERR",
    rb"All log messages before absl::InitializeLog\(\) is called are written to STDERR",
    rb"NORM_RECT without IMAGE_DIMENSIONS",
    rb"Feedback manager requires a model with a single signature",
    rb"Using NORM_RECT",
    rb"GL version:|OpenGL error checking is disabled",
))
ENV_SHOW_ALL = "GESTUREBOT_NATIVE_LOG"

_lock = threading.Lock()
_depth = 0
_saved_fd: int | None = None
_capture: IO[bytes] | None = None
dropped_total = 0  # lines dropped by this process so far (for tests and the debug log)


def is_noise(line: bytes) -> bool:
    return any(p.search(line) for p in NOISE)


def filter_lines(data: bytes) -> tuple[bytes, int]:
    """(the lines of `data` that are not noise, how many were dropped)."""
    kept, dropped = [], 0
    for line in data.splitlines(keepends=True):
        if is_noise(line):
            dropped += 1
        else:
            kept.append(line)
    return b"".join(kept), dropped


def _start() -> None:
    global _saved_fd, _capture
    sys.stderr.flush()
    _capture = tempfile.TemporaryFile()  # noqa: SIM115 - closed in _stop()
    _saved_fd = os.dup(2)
    os.dup2(_capture.fileno(), 2)


def _stop() -> int:
    global _saved_fd, _capture
    assert _saved_fd is not None and _capture is not None
    sys.stderr.flush()
    os.dup2(_saved_fd, 2)
    os.close(_saved_fd)
    _capture.seek(0)
    kept, dropped = filter_lines(_capture.read())
    _capture.close()
    _saved_fd = _capture = None
    if kept:
        os.write(2, kept)
    return dropped


@contextmanager
def filtered_native_stderr() -> Iterator[None]:
    """While inside, fd 2 goes to a file; on the way out its non-noise lines are written back."""
    global _depth, dropped_total
    if env(ENV_SHOW_ALL) == "all":
        yield
        return
    with _lock:
        if _depth == 0:
            _start()
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                dropped = _stop()
                dropped_total += dropped
                if dropped:
                    log.debug("dropped %d MediaPipe/LiteRT start-up lines", dropped)
