"""build-dataset on videos that give no training data (paper IV-B: every video is judged): a
video without speech, a 0.48 s video and a one-frame video each get a recorded verdict, and the
build exits 0, also when it is run again (before: `estimate_poses` failed on every rerun with
"has no clips: run segment_speakers first").

Real Prefect (test harness, then the real CLI with its own API), the real speaker stage and the
real pose model.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flows.build_dataset import build_dataset
from flows.runtime import run_flow
from storage_schemas import io
from storage_schemas.core.settings import Settings
from tasks.sources.synth_show import SynthShowConfig, generate_show
from tasks.sources.synth_show.stage import show_folder
from tests.helpers import REPO_ROOT
from tests.tasks.media_factory import make_mp4

pytestmark = pytest.mark.slow


@pytest.fixture
def manifest(tmp_path: Path, settings: Settings) -> Path:
    """One 10 s Synth Show episode (two people, so the show-level stages have data) beside a
    video with audio but no speech, one of 0.48 s (12 frames, shorter than any clip) and one
    of one frame (0.04 s)."""
    synth = SynthShowConfig(show="odd", n_episodes=1, seed=7, min_duration_s=10.0,
                            max_duration_s=10.0)
    # rendered now (the build finds it cached) so its host sample can be the show's enrollment
    (episode,) = generate_show(synth, show_folder(synth, settings), workers=1)
    videos = tmp_path / "videos"
    rng = np.random.default_rng(0)
    make_mp4(videos / "quiet.mp4", wav=0.002 * rng.standard_normal(3 * 16000), size=(64, 48))
    make_mp4(videos / "one.mp4", wav=np.zeros(640), size=(64, 48))  # 0.04 s: one frame
    make_mp4(videos / "short.mp4", wav=0.1 * rng.standard_normal(7680), size=(64, 48))  # 0.48 s
    (tmp_path / "show.toml").write_text(f"""
[show]
name = "odd"
host = "Synth Host"
host_side = "left"
[host_enrollment]
file = "{episode.enrollment}"
[segmentation]
min_clip_s = 1.0
max_clip_s = 20.0
[[sources]]
files = "videos/*.mp4"
guests = 2
[[sources]]
synth = {{ episodes = 1, seed = 7, min_duration_s = 10.0, max_duration_s = 10.0 }}
""")
    return tmp_path / "show.toml"


def test_no_speech_and_one_frame_videos_get_verdicts_and_the_build_succeeds(
        prefect_harness, manifest: Path, settings: Settings) -> None:
    state = run_flow(build_dataset, settings, None, manifest=str(manifest))
    assert state.is_completed(), state.message
    summary = state.result()
    assert summary.failed == []
    verdicts = {r["video_id"]: r for r in io.read("video_poses", settings, show="odd").to_dicts()}
    videos = {r["video_id"]: r for r in io.read("videos", settings, show="odd").to_dicts()}
    assert set(videos) == set(verdicts) == {"odd-7-e000", "quiet", "one", "short"}
    assert all(v["status"] == "ok" for v in videos.values())
    quiet, one = verdicts["quiet"], verdicts["one"]
    assert quiet["verdict"] == "no speech" and "no speech turn" in quiet["detail"], quiet
    assert (quiet["n_frames"], quiet["clips_judged"]) == (75, 0)
    assert one["verdict"] == "too short" and one["n_frames"] == 1, one
    assert "1 frame(s)" in one["detail"]
    assert verdicts["short"]["verdict"] in {"too short", "no speech", "no candidate clip"}, \
        verdicts["short"]
    # Each video was segmented with its own source entry's guests (files: 2; synth: [show]'s 1).
    guests = {r["video_id"]: r["guests"]
              for r in io.read("segmentations", settings, show="odd").to_dicts()}
    assert guests == {"odd-7-e000": 1, "quiet": 2, "one": 2, "short": 2}, guests
    assert verdicts["odd-7-e000"]["verdict"] == "clips judged"
    assert verdicts["odd-7-e000"]["clips_kept"] >= 1
    # the outcomes list every branch of the odd videos as completed
    pose_states = {o.item: o.state for o in summary.outcomes if o.stage == "estimate_poses"}
    assert pose_states == {v: "Completed" for v in ("odd-7-e000", "quiet", "one", "short")}

    # Run again, as a user does, through the real CLI (its own temporary Prefect API): the
    # same verdicts, exit 0.
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_API")}
    env.update(GESTUREBOT_DATA=settings.data_root, PREFECT_HOME=str(manifest.parent / "prefect"))
    again = subprocess.run([sys.executable, "-m", "flows.cli", "build", str(manifest)],
                           cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=1500)
    assert again.returncode == 0, (again.stdout[-3000:], again.stderr[-3000:])
    assert "Traceback" not in again.stderr, again.stderr[-3000:]
    rerun = {r["video_id"]: r["verdict"]
             for r in io.read("video_poses", settings, show="odd").to_dicts()}
    assert rerun == {v: r["verdict"] for v, r in verdicts.items()}
