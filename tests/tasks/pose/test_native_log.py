"""MediaPipe/LiteRT start-up chatter is dropped from fd 2; everything else still gets through.

The real check runs the real pose stage's per-range estimator (`estimate_range`: decode +
PoseLandmarker) on a small video in a fresh process and counts the lines it writes to stderr.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tasks.pose.native_log import NOISE, filter_lines, is_noise
from tests.tasks.media_factory import make_mp4

REPO = Path(__file__).resolve().parents[3]

SCRIPT = """
import os, sys
from storage_schemas.core.settings import Settings
from tasks.pose.batch import RangeJob, estimate_range
from tasks.pose.bundle import ensure_pose_bundle
from tasks.pose.decode import FrameRange
from tasks.pose.estimator import EstimatorConfig
from tasks.pose.native_log import filtered_native_stderr

model = str(ensure_pose_bundle(Settings(data_root=sys.argv[2]), None))
for start in (0, 10):  # two jobs: two landmarkers, as for two clips
    estimate_range(RangeJob(sys.argv[1], FrameRange(start, start + 10), EstimatorConfig(), model))
with filtered_native_stderr():
    os.write(2, b"E0000 a real native error\\n")
print("done", flush=True)
"""


def test_filter_keeps_everything_that_is_not_known_noise() -> None:
    data = (b"WARNING: [model_load.cc:402] Sparsity tensors may not yet be fully supported.\n"
            b"E1221 12:00:00 calculator.cc:12] something real broke\n"
            b"INFO: [environment.cc:36] Creating LiteRT environment with options\n")
    kept, dropped = filter_lines(data)
    assert kept == b"E1221 12:00:00 calculator.cc:12] something real broke\n"
    assert dropped == 2
    assert not is_noise(b"Traceback (most recent call last):")
    assert len(NOISE) >= 10


@pytest.mark.slow
def test_the_pose_estimator_writes_no_noise_to_stderr(tmp_path: Path) -> None:
    video = make_mp4(tmp_path / "clip.mp4", seconds=1.0, size=(320, 240))
    env = {**os.environ, "PYTHONPATH": str(REPO)}

    def run(extra: dict[str, str]) -> list[bytes]:
        done = subprocess.run([sys.executable, "-c", SCRIPT, str(video), str(tmp_path / "d")],
                              cwd=REPO, env={**env, **extra}, capture_output=True, timeout=300)
        assert done.returncode == 0, done.stderr.decode()[-3000:]
        assert done.stdout.strip().endswith(b"done")
        return done.stderr.splitlines()

    unfiltered = run({"GESTUREBOT_NATIVE_LOG": "all"})
    noise = [line for line in unfiltered if is_noise(line)]
    assert len(noise) >= 20, unfiltered  # the chatter is there without the filter...
    filtered = run({})
    assert [line for line in filtered if is_noise(line)] == []  # ...and gone with it
    assert b"E0000 a real native error" in filtered  # a real message still gets through
