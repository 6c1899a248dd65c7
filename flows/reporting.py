"""What a flow run did, branch by branch: outcomes of mapped work and the summary artifact.

A mapped stage fails only its own branch (one video, one clip); `outcomes` turns the branches'
final states into plain records, and `publish_summary` writes them, with the row count of every
table, as a Prefect table artifact plus a markdown artifact visible in the UI on the flow run.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import polars as pl
from prefect import get_run_logger, task
from prefect.artifacts import create_markdown_artifact, create_table_artifact
from prefect.futures import PrefectFuture, wait

from storage_schemas import TABLES, io, views
from storage_schemas.core.errors import GesturebotError
from storage_schemas.core.settings import Settings
from tasks.sources.video_rows import VideoRecord


@dataclass(frozen=True)
class Outcome:
    """The final state of one branch of a mapped stage."""

    stage: str
    item: str
    state: str
    ok: bool
    message: str = ""


def outcomes(stage: str, items: Iterable[object],
             futures: Sequence[PrefectFuture]) -> list[Outcome]:
    """Wait for `futures` (one per item) and record how each branch ended."""
    wait(list(futures))
    records = []
    for item, future in zip(items, futures, strict=True):
        state = future.state
        message = "" if state.is_completed() else (state.message or "")
        first_line = message.splitlines()[0][:300] if message else ""
        records.append(Outcome(stage, str(item), state.name or str(state.type),
                               state.is_completed(), first_line))
    return records


def row_outcomes(stage: str, records: Iterable[VideoRecord]) -> list[Outcome]:
    """Outcomes of a stage that records failures as rows (`status`/`error`, e.g. download)."""
    return [Outcome(stage, r.video_id, "Completed" if r.ok else "Failed", r.ok,
                    (r.error or "")[:300]) for r in records]


def failed(records: Iterable[Outcome]) -> list[Outcome]:
    return [r for r in records if not r.ok]


class BranchesFailed(GesturebotError):
    """Some branches of a flow run failed; the others completed (see the summary artifact)."""


def raise_if_failed(flow_name: str, records: Sequence[Outcome]) -> None:
    """End the flow run Failed when any branch failed (after the summary is published)."""
    bad = failed(records)
    if bad:
        raise BranchesFailed(
            f"{flow_name}: {len(bad)} branch(es) failed "
            f"({', '.join(f'{r.stage}[{r.item}]' for r in bad)}); the others completed. See "
            "the summary artifact, fix the input, and rerun: completed work is cached")


def all_ok(items: Iterable[str], records: Iterable[Outcome]) -> list[str]:
    """The items none of whose branches failed (in `items`' order)."""
    bad = {r.item for r in failed(records)}
    return [item for item in items if item not in bad]


def table_counts(settings: Settings, show: str | None = None) -> dict[str, int]:
    """Rows per table (of `show` when given; 0 for tables not written yet)."""
    counts = {}
    for name, spec in TABLES.items():
        frame = io.scan(spec, settings)
        if show is not None:
            frame = frame.filter(pl.col("show") == show)
        counts[name] = frame.select(pl.len()).collect().item()
    return counts


def speaker_verdicts(records: Sequence[Outcome], settings: Settings) -> list[dict[str, str]]:
    """The speaker stage's video verdicts (`segmentations`) for the videos of this run."""
    videos = sorted({r.item for r in records if r.stage == "segment_speakers" and r.ok})
    if not videos or not io.partitions(TABLES["segmentations"], settings):
        return []
    found = (io.scan(TABLES["segmentations"], settings)
             .filter(pl.col("video_id").is_in(videos) & pl.col("verdicts").is_not_null())
             .select("show", "video_id", "verdicts", "voices").sort("show", "video_id")
             .collect())
    return found.to_dicts()


@dataclass
class ClipVerdicts:
    """What the speaker and pose stages made of one group of videos (paper IV-A, IV-B).

    Counts of clips (speaker turns), by the stage that dropped them and its reason (the reason
    up to its first parenthesis: `shorter than min_clip_s (0.6 s < 1.0 s)` counts as
    `shorter than min_clip_s`); `layouts` counts the pose-judged clips per layout of their
    usable shots; `verdicts` counts the videos per speaker-stage verdict (`segmentations`).
    """

    videos: int = 0
    clips: int = 0
    speaker_kept: int = 0
    speaker_dropped: Counter[str] = field(default_factory=Counter)
    pose_kept: int = 0
    pose_dropped: Counter[str] = field(default_factory=Counter)
    layouts: Counter[str] = field(default_factory=Counter)
    closeup_frames: int = 0
    usable_s: float = 0.0
    verdicts: Counter[str] = field(default_factory=Counter)


def _reason(text: str) -> str:
    return text.split(" (", 1)[0].split(":", 1)[0].strip()


def clip_verdicts(settings: Settings, show: str,
                  group_of: Callable[[str], str | None]) -> dict[str, ClipVerdicts]:
    """The speaker and pose stages' verdicts on the estimated clips of `show`'s videos, grouped
    by `group_of(video_id)` (videos it maps to None are left out), groups in first-seen order
    of the sorted video ids. Ground-truth clips (Synth Show fast mode) judge nothing: left out.
    """
    # Both stages' verdicts are the `clip_status` view's; the pose stage's layouts and close-up
    # frames are joined on. A table not written yet reads as empty.
    clips = (views.clip_status(settings)
             .filter((pl.col("show") == show) & (pl.col("source") == "estimated"))
             .select("video_id", "clip_id", "start_s", "end_s", "kept", "drop_reason",
                     "pose_kept", "pose_drop_reason")
             .join(io.scan("clip_poses", settings).select("clip_id", "layout", "closeup_frames"),
                   on="clip_id", how="left"))
    verdicts: dict[str, str | None] = dict(
        io.scan("segmentations", settings).filter(pl.col("show") == show)
        .select("video_id", "verdicts").collect().iter_rows())
    groups: dict[str, ClipVerdicts] = {}
    seen: set[str] = set()
    for row in clips.sort("video_id", "start_s").collect().iter_rows(named=True):
        group = group_of(row["video_id"])
        if group is None:
            continue
        counts = groups.setdefault(group, ClipVerdicts())
        if row["video_id"] not in seen:
            seen.add(row["video_id"])
            counts.videos += 1
            for verdict in (verdicts.get(row["video_id"]) or "").split("; "):
                if verdict:
                    counts.verdicts[verdict] += 1
        counts.clips += 1
        if not row["kept"]:
            counts.speaker_dropped[_reason(row["drop_reason"] or "dropped")] += 1
            continue
        counts.speaker_kept += 1
        if row["layout"]:
            counts.layouts[row["layout"]] += 1
        counts.closeup_frames += row["closeup_frames"] or 0
        if row["pose_kept"]:
            counts.pose_kept += 1
            counts.usable_s += row["end_s"] - row["start_s"]
        elif row["pose_kept"] is not None:
            counts.pose_dropped[_reason(row["pose_drop_reason"] or "dropped")] += 1
    return groups


def summary_markdown(title: str, records: Sequence[Outcome], counts: dict[str, int],
                     verdicts: Sequence[dict[str, str]] = ()) -> str:
    """The summary as Markdown: per-stage totals, failed branches, speaker verdicts, tables."""
    lines = [f"# {title}", "", "| stage | branches | completed | cached | failed |",
             "|---|---|---|---|---|"]
    for stage in dict.fromkeys(r.stage for r in records):
        mine = [r for r in records if r.stage == stage]
        cached = sum(r.state == "Cached" for r in mine)
        done = sum(r.ok for r in mine) - cached
        lines.append(f"| {stage} | {len(mine)} | {done} | {cached} | {len(failed(mine))} |")
    bad = failed(records)
    if bad:
        lines += ["", "## Failed branches", "", "| stage | item | state | message |",
                  "|---|---|---|---|"]
        lines += [f"| {r.stage} | {r.item} | {r.state} | {r.message.replace('|', '/')} |"
                  for r in bad]
    if verdicts:
        lines += ["", "## Speaker verdicts (clips of these videos need a look)", "",
                  "| show | video | verdicts | voices |", "|---|---|---|---|"]
        lines += [f"| {v['show']} | {v['video_id']} | {v['verdicts']} | {v['voices']} |"
                  for v in verdicts]
    lines += ["", "## Tables", "", "| table | rows |", "|---|---|"]
    lines += [f"| {name} | {rows} |" for name, rows in counts.items()]
    return "\n".join(lines) + "\n"


@task(name="publish_summary")
def publish_summary(flow_name: str, records: list[Outcome], settings: Settings,
                    show: str | None = None) -> dict[str, int]:
    """Write the run's summary artifacts; returns the table row counts (of `show` if given)."""
    counts = table_counts(settings, show)
    verdicts = speaker_verdicts(records, settings)
    key = flow_name.lower().replace("_", "-")
    create_table_artifact(
        key=f"{key}-branches",
        table=[{"stage": r.stage, "item": r.item, "state": r.state, "message": r.message}
               for r in records],
        description=f"{flow_name}: the final state of every mapped branch",
    )
    create_markdown_artifact(key=f"{key}-summary",
                             markdown=summary_markdown(flow_name, records, counts, verdicts),
                             description=f"{flow_name}: stages, failures and table sizes")
    bad = failed(records)
    logger = get_run_logger()
    logger.info("%s: %d branches, %d failed; rows per table %s", flow_name, len(records),
                len(bad), counts)
    for record in bad:
        logger.warning("failed branch %s[%s]: %s %s", record.stage, record.item, record.state,
                       record.message)
    for v in verdicts:
        logger.warning("speaker verdict %s/%s: %s (voices: %s)", v["show"], v["video_id"],
                       v["verdicts"], v["voices"])
    return counts
