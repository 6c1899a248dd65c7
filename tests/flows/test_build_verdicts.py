"""build-dataset on videos that give no training data (paper IV-B: every video is judged): a
video without speech and a one-frame video each get a recorded verdict, and the build exits 0.

Real Prefect (test harness), the real speaker stage and the real pose model.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flows.build_dataset import build_dataset
from flows.runtime import run_flow
from storage_schemas import io
from storage_schemas.core.settings import Settings
from tasks.sources.synth_show import SynthShowConfig, generate_show
from tasks.sources.synth_show.stage import show_folder
from tests.tasks.media_factory import make_mp4

pytestmark = pytest.mark.slow


@pytest.fixture
def manifest(tmp_path: Path, settings: Settings) -> Path:
    """One 10 s Synth Show episode (two people, so the show-level stages have data) beside a
    video with audio but no speech and a video of one frame (0.04 s)."""
    synth = SynthShowConfig(show="odd", n_episodes=1, seed=7, min_duration_s=10.0,
                            max_duration_s=10.0)
    # rendered now (the build finds it cached) so its host sample can be the show's enrollment
    (episode,) = generate_show(synth, show_folder(synth, settings), workers=1)
    videos = tmp_path / "videos"
    rng = np.random.default_rng(0)
    make_mp4(videos / "quiet.mp4", wav=0.002 * rng.standard_normal(3 * 16000), size=(64, 48))
    make_mp4(videos / "one.mp4", wav=np.zeros(640), size=(64, 48))  # 0.04 s: one frame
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
    assert set(videos) == set(verdicts) == {"odd-7-e000", "quiet", "one"}
    assert all(v["status"] == "ok" for v in videos.values())
    quiet, one = verdicts["quiet"], verdicts["one"]
    assert quiet["verdict"] == "no speech" and "no speech turn" in quiet["detail"], quiet
    assert (quiet["n_frames"], quiet["clips_judged"]) == (75, 0)
    assert one["verdict"] == "too short" and one["n_frames"] == 1, one
    assert "1 frame(s)" in one["detail"]
    assert verdicts["odd-7-e000"]["verdict"] == "clips judged"
    assert verdicts["odd-7-e000"]["clips_kept"] >= 1
    # the outcomes list every branch of the odd videos as completed
    pose_states = {o.item: o.state for o in summary.outcomes if o.stage == "estimate_poses"}
    assert pose_states == {"odd-7-e000": "Completed", "quiet": "Completed", "one": "Completed"}
