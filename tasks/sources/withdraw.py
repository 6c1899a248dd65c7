"""Stage `withdraw_videos`: the dataset follows the manifest.

A video that left the show's manifest (a file removed from a `files` source, an id taken out,
a video now outside `max_videos` or the date filters), or whose branch failed in this build,
has its rows removed from every table derived from it, in the same build, before the
show-level stages (normalisation statistics, word vectors, samples) read them. So a withdrawn
or broken video never keeps feeding training with rows from an earlier build.

Each table's rows are removed by the function of the stage that owns the table (one writer per
table). Episodes written by the Synth Show's ground-truth mode (`clips.source =
'ground_truth'`) are not manifest videos and are left alone.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import polars as pl
from prefect import get_run_logger, task
from prefect.cache_policies import NO_CACHE

from storage_schemas import io
from storage_schemas.core.settings import Settings
from tasks.audio.speakers import remove_clips
from tasks.audio.transcripts import remove_words
from tasks.core.retries import transient_only
from tasks.gesture.normalize import remove_normalized
from tasks.learning.samples import remove_samples
from tasks.pose.stage import remove_pose_outputs

# Every table with rows per video, and the owning stage's removal function.
REMOVERS: dict[str, Callable[[str, str, Settings], int]] = {
    "samples": remove_samples,
    "poses_normalized": remove_normalized,
    "poses+clip_poses+video_poses": remove_pose_outputs,
    "words": remove_words,
    "clips": remove_clips,
}
PER_VIDEO_TABLES = ("segmentations", "clips", "words", "clip_poses", "video_poses", "poses",
                    "poses_normalized", "samples")


@dataclass(frozen=True)
class Withdrawn:
    """The videos whose rows a build removed, and how many rows per table."""

    show: str
    video_ids: tuple[str, ...]
    rows_removed: tuple[tuple[str, int], ...]


def pipeline_videos(settings: Settings, show: str) -> set[str]:
    """Videos of `show` with rows in a per-video table, the ground-truth episodes left out."""
    found: set[str] = set()
    for table in PER_VIDEO_TABLES:
        found |= {p["video_id"] for p in io.partitions(table, settings, show=show)}
    ground_truth = set(
        io.scan("clips", settings).filter((pl.col("show") == show)
                                          & (pl.col("source") == "ground_truth"))
        .select("video_id").unique().collect().get_column("video_id").to_list())
    return found - ground_truth


def withdraw(show: str, keep: Sequence[str], settings: Settings) -> Withdrawn:
    """Remove the rows of every pipeline video of `show` not in `keep`."""
    gone = sorted(pipeline_videos(settings, show) - set(keep))
    removed: dict[str, int] = {}
    for video_id in gone:
        for table, remove in REMOVERS.items():
            removed[table] = removed.get(table, 0) + remove(show, video_id, settings)
    return Withdrawn(show, tuple(gone), tuple(sorted(removed.items())))


@task(name="withdraw_videos", retry_condition_fn=transient_only, retries=2,
      retry_delay_seconds=[1, 10], cache_policy=NO_CACHE)
def withdraw_videos(show: str, keep: list[str], settings: Settings) -> Withdrawn:
    """Stage: drop the rows of videos that left the manifest or failed in this build."""
    result = withdraw(show, keep, settings)
    if result.video_ids:
        get_run_logger().warning(
            "%s: rows of %d video(s) removed (withdrawn from the manifest or failed in this "
            "build): %s; rows per table: %s", show, len(result.video_ids),
            ", ".join(result.video_ids), dict(result.rows_removed))
    return result
