"""The build summary shows the speaker stage's video verdicts beside the branch outcomes."""

from __future__ import annotations

from flows.reporting import Outcome, speaker_verdicts, summary_markdown
from storage_schemas.core.settings import Settings
from storage_schemas.core.vocab import HOST_NOT_FOUND
from tasks.audio.speakers.stage import SEGMENTATIONS, write_segmentation


def _row(video_id: str, verdicts: str | None) -> dict[str, object]:
    return SEGMENTATIONS.row(show="s", video_id=video_id, guests=1, n_voices=2,
                             voices="guest 40.0 s, guest2 30.0 s", host_similarity=0.6,
                             host_margin=0.01, speech_s=70.0, verdicts=verdicts)


def test_verdicts_of_the_run_are_in_the_summary(settings: Settings) -> None:
    assert speaker_verdicts([Outcome("segment_speakers", "a", "Completed", True)],
                            settings) == []  # no table yet
    write_segmentation("s", "a", _row("a", HOST_NOT_FOUND), settings)
    write_segmentation("s", "b", _row("b", None), settings)
    write_segmentation("s", "c", _row("c", HOST_NOT_FOUND), settings)  # not in this run
    records = [Outcome("segment_speakers", v, "Completed", True) for v in ("a", "b")]
    verdicts = speaker_verdicts(records, settings)
    assert [(v["video_id"], v["verdicts"]) for v in verdicts] == [("a", HOST_NOT_FOUND)]
    text = summary_markdown("build-dataset", records, {"clips": 0}, verdicts)
    assert "## Speaker verdicts" in text
    assert "| s | a | host not found | guest 40.0 s, guest2 30.0 s |" in text
    assert "| s | b |" not in text
