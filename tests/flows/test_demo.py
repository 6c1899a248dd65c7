"""The demo's rendered part films every broadcast condition, and its summary says per condition
what the speaker and pose stages kept and dropped (fast: the manifest and the summary logic on
tables written here, not a demo run)."""

from __future__ import annotations

from pathlib import Path

import pytest

from flows import console
from flows.demo import (
    BROADCAST_CONDITIONS,
    FAST_SEED_OFFSET,
    PLAIN,
    DemoConfig,
    condition_lines,
    print_conditions,
    write_manifest,
)
from flows.reporting import clip_verdicts
from storage_schemas import io
from storage_schemas.core.settings import Settings
from storage_schemas.core.vocab import GUEST, HOST, MORE_VOICES, OTHER
from tasks.audio.speakers.stage import (
    CLIPS,
    DROP_NON_SPEECH,
    DROP_OTHER,
    DROP_OVERLAP,
    SEGMENTATIONS,
    write_clips,
    write_segmentation,
)
from tasks.pose.filters import CLOSE_UP_ONE, MORE_THAN_TWO
from tasks.pose.stage import CLIP_POSES
from tasks.sources.manifest import ShowManifest
from tasks.sources.plan import synth_config


def _configs(config: DemoConfig, tmp_path: Path) -> list:
    manifest = ShowManifest.load(write_manifest(config, Settings(data_root=str(tmp_path))))
    return [synth_config(manifest.name, s.options) for s in manifest.sources]


def test_the_demo_renders_each_broadcast_condition_from_its_own_seed(tmp_path: Path) -> None:
    config = DemoConfig()
    plain, broadcast, split, third = _configs(config, tmp_path)
    assert (plain.n_episodes, plain.broadcast_sound, plain.camera_cuts, plain.split_screen,
            plain.third_person) == (2, False, False, False, False)
    assert broadcast.broadcast_sound and broadcast.camera_cuts and broadcast.cross_talk > 0
    assert broadcast.audience_snr_db is not None and broadcast.music_snr_db is not None
    assert broadcast.reactions_per_min > 0 and not broadcast.split_screen
    assert split.split_screen and not split.broadcast_sound and not split.third_person
    assert third.third_person and not third.split_screen and not third.camera_cuts
    for show in (broadcast, split, third):
        assert show.n_episodes == 1
        assert (show.min_duration_s, show.max_duration_s) == config.durations
    # No two episodes share a video id: rendered, broadcast and fast-mode seeds all differ.
    fast = config.fast_show()
    ids = [c.video_id(i) for c in (plain, broadcast, split, third, fast)
           for i in range(c.n_episodes)]
    assert len(ids) == len(set(ids)) == 2 + 3 + config.fast_episodes
    assert fast.seed == config.seed + FAST_SEED_OFFSET
    # Each rendered video id names its condition; the fast-mode ones none.
    assert [config.condition_of(plain.video_id(i)) for i in range(2)] == [PLAIN, PLAIN]
    assert [config.condition_of(c.video_id(0)) for c in (broadcast, split, third)] == \
        [c.name for c in BROADCAST_CONDITIONS]
    assert config.condition_of(fast.video_id(0)) is None
    assert config.condition_of("other-0-e000") is None


def test_the_broadcast_episodes_are_sized_and_turned_off_by_a_setting(tmp_path: Path) -> None:
    off = DemoConfig.from_env({"GESTUREBOT_DEMO_BROADCAST": "0"})
    (only,) = _configs(off, tmp_path / "off")
    assert only.n_episodes == 2 and not only.broadcast_sound
    assert off.conditions() == {off.seed: PLAIN}
    two = DemoConfig.from_env({"GESTUREBOT_DEMO_BROADCAST": "2",
                               "GESTUREBOT_DEMO_EPISODE_S": "12"})
    configs = _configs(two, tmp_path / "two")
    assert [c.n_episodes for c in configs] == [2, 2, 2, 2]
    assert {(c.min_duration_s, c.max_duration_s) for c in configs} == {(12.0, 18.0)}
    with pytest.raises(Exception, match="broadcast episodes"):
        DemoConfig(broadcast_episodes=-1)


def _clip(video_id: str, index: int, speaker: str, reason: str | None,
          source: str = "estimated") -> dict[str, object]:
    return CLIPS.row(show="synth", video_id=video_id, clip_id=f"{video_id}-c{index:04d}",
                     clip_index=index, start_s=2.0 * index, end_s=2.0 * index + 1.5,
                     speaker=speaker, confidence=0.9, source=source, kept=reason is None,
                     drop_reason=reason)


def _pose(video_id: str, index: int, reason: str | None, layout: str,
          closeup_frames: int = 0) -> dict[str, object]:
    return CLIP_POSES.row(show="synth", video_id=video_id, clip_id=f"{video_id}-c{index:04d}",
                          kept=reason is None, drop_reason=reason,
                          n_frames=0 if reason else 37, two_person_fraction=1.0, n_shots=1,
                          short_shot_frames=0, layout=layout, closeup_frames=closeup_frames)


def _segmentation(video_id: str, verdicts: str | None) -> dict[str, object]:
    return SEGMENTATIONS.row(show="synth", video_id=video_id, guests=1, n_voices=2,
                             voices="host 10.0 s, guest 9.0 s", host_similarity=0.8,
                             host_margin=0.3, speech_s=19.0, verdicts=verdicts)


def _write(settings: Settings, video_id: str, clips: list, poses: list,
           verdicts: str | None = None) -> None:
    write_clips("synth", video_id, clips, settings)
    if poses:
        io.write_partition(CLIP_POSES, poses, settings, show="synth", video_id=video_id)
    write_segmentation("synth", video_id, _segmentation(video_id, verdicts), settings)


def test_the_summary_counts_verdicts_and_reasons_per_condition(
        settings: Settings, capsys: pytest.CaptureFixture[str]) -> None:
    config = DemoConfig()
    assert clip_verdicts(settings, "synth", config.condition_of) == {}  # no tables yet
    plain, broadcast, third = "synth-0-e000", "synth-10-e000", "synth-12-e000"
    _write(settings, plain, [_clip(plain, 0, HOST, None), _clip(plain, 1, GUEST, None)],
           [_pose(plain, 0, None, "two-shot"), _pose(plain, 1, None, "two-shot")])
    _write(settings, broadcast,
           [_clip(broadcast, 0, HOST, None), _clip(broadcast, 1, GUEST, DROP_OVERLAP),
            _clip(broadcast, 2, GUEST, DROP_NON_SPEECH), _clip(broadcast, 3, HOST, None),
            _clip(broadcast, 4, GUEST, "shorter than min_clip_s (0.56 s < 1.00 s)"),
            _clip(broadcast, 5, GUEST, DROP_OVERLAP)],
           [_pose(broadcast, 0, None, "two-shot+close-up", closeup_frames=40),
            _pose(broadcast, 3, CLOSE_UP_ONE, "close-up")])
    _write(settings, third,
           [_clip(third, 0, HOST, None), _clip(third, 1, OTHER, DROP_OTHER),
            _clip(third, 2, GUEST, None)],
           [_pose(third, 0, None, "two-shot"), _pose(third, 2, MORE_THAN_TWO, "two-shot")],
           verdicts=MORE_VOICES)
    fast = config.fast_show().video_id(0)  # ground truth: not judged by the stages, left out
    write_clips("synth", fast, [_clip(fast, 0, HOST, None, source="ground_truth")], settings)

    verdicts = clip_verdicts(settings, "synth", config.condition_of)
    assert list(verdicts) == [PLAIN, BROADCAST_CONDITIONS[0].name, BROADCAST_CONDITIONS[2].name]
    p, b, t = verdicts.values()
    assert (p.videos, p.clips, p.speaker_kept, p.pose_kept, dict(p.speaker_dropped)) == \
        (1, 2, 2, 2, {})
    assert p.usable_s == pytest.approx(3.0)
    assert dict(b.speaker_dropped) == {"overlap": 2, "not speech": 1,
                                       "shorter than min_clip_s": 1}
    assert (b.speaker_kept, b.pose_kept, dict(b.pose_dropped)) == (2, 1, {CLOSE_UP_ONE: 1})
    assert dict(b.layouts) == {"two-shot+close-up": 1, "close-up": 1}
    assert b.closeup_frames == 40 and not b.verdicts
    assert dict(t.speaker_dropped) == {"not the host or a guest": 1}
    assert dict(t.pose_dropped) == {MORE_THAN_TWO: 1} and dict(t.verdicts) == {MORE_VOICES: 1}

    lines = condition_lines(verdicts)
    assert lines[:4] == [f"{PLAIN}: 1 video, 2 clips", "  speaker stage: 2 kept; dropped: none",
                         "  pose stage:    2 kept (3.0 s usable); dropped: none; layouts: "
                         "2 two-shot", "  video verdicts: none"]
    assert lines[5] == ("  speaker stage: 2 kept; dropped: 2 overlap, 1 not speech, "
                        "1 shorter than min_clip_s")
    assert lines[6].startswith(f"  pose stage:    1 kept (1.5 s usable); dropped: 1 {CLOSE_UP_ONE}")
    assert lines[6].endswith("; 40 close-up frames left out")
    assert lines[11] == f"  video verdicts: 1 {MORE_VOICES}"

    console.out.width = 300  # rich wraps at the terminal's width; the test reads whole cells
    print_conditions(settings, config)
    out = capsys.readouterr().out
    assert "third person" in out and "1 more than two people" in out
    assert "RESULT demo_broadcast_sound_camera_cuts_usable_clips=1" in out
    assert "RESULT demo_plain_two_shot_clips=2" in out
