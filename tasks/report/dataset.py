"""A show's dataset report: what every video became, with pictures (paper IV-A to IV-C).

`write_dataset_report` reads the show's tables and writes `<data root>/reports/<show>/`:
`index.html` (no script, no external resource: it opens from the file system or any static
server) and the files it shows:

- per video: its verdict (ok, or the download/decode error), clips kept and the drop reasons of
  the speaker stage and of the pose stage;
- a **speaker timeline** (inline SVG): every turn from start to end, coloured by speaker,
  dropped turns faded, with the reason in its tooltip;
- a **pose-quality figure** per video (PNG): per clip, the fraction of frames with both people
  tracked (the pose filter's 90 % rule) and the mean keypoint visibility;
- **thumbnails with the extracted skeletons drawn over the video frame** (JPEG): the middle
  frame of a few kept clips, host in blue and guest in orange, the paper's 12 keypoints joined
  by the skeleton's bones;
- the **avatar preview**: the newest `gesturebot synthesize` video of the data root, re-encoded
  as WebM (VP9) so every browser plays it.

The Prefect task `dataset_report` runs it at the end of `build-dataset` and links the page from
a Prefect artifact.
"""

from __future__ import annotations

import html
import logging
import os
import re
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np
import polars as pl
from prefect import task

from storage_schemas import files, io, layout, views
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import N_KEYPOINTS, SKELETON
from storage_schemas.core.vocab import GUEST, HOST, OTHER
from tasks.core.caching import stage_cache
from tasks.core.retries import transient_only

log = logging.getLogger(__name__)

COLOURS = {HOST: "#1f77b4", GUEST: "#ff7f0e", OTHER: "#7f7f7f"}
BGR = {HOST: (180, 119, 31), GUEST: (14, 127, 255)}


@dataclass(frozen=True)
class ReportConfig:
    """thumbnails_per_video: kept clips pictured per video; thumbnail_width in pixels."""

    thumbnails_per_video: int = 3
    thumbnail_width: int = 480

    def __post_init__(self) -> None:
        if self.thumbnails_per_video < 0 or self.thumbnail_width < 64:
            raise ValueError("thumbnails_per_video must be >= 0 and thumbnail_width >= 64")


@dataclass(frozen=True)
class ReportResult:
    """Where the report is and what it shows."""

    show: str
    path: str  # index.html
    videos: int
    images: int
    has_avatar: bool

    def stale_reason(self, settings: Settings) -> str | None:
        """The cache contract (tasks/core/caching.py): a deleted report is written again."""
        index = report_dir(settings, self.show) / "index.html"
        return None if files.exists(settings, index) else f"dataset report {index} is missing"


def report_dir(settings: Settings, show: str) -> Path:
    return settings.local_path(layout.REPORTS_DIR, layout.validate_id(show, "show"))


def _media_path(settings: Settings, stored: str | None) -> str | None:
    resolved = layout.resolve_stored(settings, stored)
    return resolved if resolved and Path(resolved).is_file() else None


# --- pictures ---------------------------------------------------------------------------------


def timeline_svg(clips: pl.DataFrame, duration_s: float, width: int = 900) -> str:
    """Speaker turns as bars on a time axis; dropped turns faded, reasons in the tooltips."""
    height, bar_y, bar_h = 46, 6, 22
    duration = max(duration_s, float(clips["end_s"].max() or 0.0), 1e-6)
    scale = width / duration
    parts = [f'<svg class="timeline" viewBox="0 0 {width} {height}" width="{width}" '
             f'height="{height}" role="img" aria-label="speaker timeline">',
             f'<rect x="0" y="{bar_y}" width="{width}" height="{bar_h}" fill="#f3f3f3"/>']
    for clip in clips.iter_rows(named=True):
        x, w = clip["start_s"] * scale, max((clip["end_s"] - clip["start_s"]) * scale, 1.0)
        usable = bool(clip.get("usable"))
        reason = clip.get("drop_reason") or clip.get("pose_drop_reason") or ""
        tip = (f"{clip['clip_id']}: {clip['speaker']} {clip['start_s']:.1f}-{clip['end_s']:.1f}"
               f" s" + ("" if usable else f", dropped: {reason or 'not judged'}"))
        parts.append(
            f'<rect x="{x:.1f}" y="{bar_y}" width="{w:.1f}" height="{bar_h}" '
            f'fill="{COLOURS.get(clip["speaker"], "#7f7f7f")}" '
            f'opacity="{1.0 if usable else 0.3}"><title>{html.escape(tip)}</title></rect>')
    for t in range(0, int(duration) + 1, max(1, int(duration // 10) or 1)):
        parts.append(f'<text x="{t * scale:.1f}" y="{height - 4}" font-size="10">{t}s</text>')
    parts.append("</svg>")
    return "".join(parts)


def quality_figure(status: pl.DataFrame, visibility: dict[str, float], path: Path) -> None:
    """Per clip: two-person fraction (the 90 % rule) and mean visibility, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    judged = status.filter(pl.col("pose_kept").is_not_null()).sort("clip_index")
    labels = [str(i) for i in judged["clip_index"].to_list()]
    fraction = judged["two_person_fraction"].fill_null(0.0).to_numpy()
    seen = np.array([visibility.get(c, np.nan) for c in judged["clip_id"].to_list()])
    fig, ax = plt.subplots(figsize=(max(4.0, 0.35 * len(labels) + 2), 2.6), dpi=100)
    x = np.arange(len(labels))
    ax.bar(x - 0.2, fraction, 0.4, label="both people tracked", color="#2ca02c")
    ax.bar(x + 0.2, np.nan_to_num(seen), 0.4, label="mean visibility", color="#9467bd")
    ax.axhline(0.9, color="k", lw=0.8, ls="--")
    ax.set_xticks(x, labels, fontsize=7)
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("clip")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def draw_skeletons(rgb: np.ndarray, people: dict[str, np.ndarray]) -> np.ndarray:
    """The frame (RGB) with each person's 12 keypoints (normalised (12, 2)) and bones drawn."""
    import cv2

    out = np.ascontiguousarray(rgb[:, :, ::-1])  # BGR for OpenCV
    h, w = out.shape[:2]
    for role, points in people.items():
        pixels = [(int(round(x * w)), int(round(y * h))) for x, y in points]
        colour = BGR.get(role, (200, 200, 200))
        for parent, child in SKELETON.bones:
            cv2.line(out, pixels[SKELETON.index(parent)], pixels[SKELETON.index(child)],
                     colour, 2, cv2.LINE_AA)
        for point in pixels:
            cv2.circle(out, point, 3, (255, 255, 255), -1, cv2.LINE_AA)
            cv2.circle(out, point, 3, colour, 1, cv2.LINE_AA)
    return out


def write_thumbnail(media: str, frame: int, people: dict[str, np.ndarray], path: Path,
                    width: int) -> bool:
    """Decode one frame, draw the skeletons over it, write a JPEG; False if it cannot."""
    import cv2

    from tasks.pose.decode import FrameRange, sample_frames

    for _, rgb in sample_frames(media, FrameRange(frame, frame + 1), max_width=width):
        return bool(cv2.imwrite(str(path), draw_skeletons(rgb, people),
                                [cv2.IMWRITE_JPEG_QUALITY, 85]))
    return False


def avatar_preview(settings: Settings, out: Path) -> Path | None:
    """The newest synthesized avatar video, as WebM (VP9) in the report folder."""
    import av

    candidates = sorted(settings.local_path(layout.SYNTHESIS_DIR).glob("*/avatar.mp4"),
                        key=lambda p: p.stat().st_mtime)
    if not candidates:
        return None
    source, target = candidates[-1], out / "avatar.webm"
    if target.exists() and target.stat().st_mtime >= source.stat().st_mtime:
        return target
    temp = out / f".tmp-{os.getpid()}-avatar.webm"
    with av.open(str(source)) as reader, av.open(str(temp), "w", format="webm") as writer:
        video = reader.streams.video[0]
        rate = Fraction(video.average_rate or 25)
        stream = writer.add_stream("libvpx-vp9", rate=rate)
        stream.width, stream.height = video.codec_context.width, video.codec_context.height
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": "34", "b:v": "0", "deadline": "realtime", "cpu-used": "8"}
        for index, frame in enumerate(reader.decode(video)):
            picture = frame.reformat(format="yuv420p")
            picture.pts, picture.time_base = index, 1 / rate  # one frame period each
            for packet in stream.encode(picture):
                writer.mux(packet)
        for packet in stream.encode():
            writer.mux(packet)
    temp.replace(target)
    return target


# --- the page ---------------------------------------------------------------------------------

_CSS = """
body{font-family:system-ui,sans-serif;margin:2em;color:#222;max-width:1000px}
h1{font-size:1.5em}h2{font-size:1.2em;border-top:1px solid #ddd;padding-top:1em}
table{border-collapse:collapse;font-size:.9em;margin:.5em 0}
td,th{border:1px solid #ddd;padding:.2em .5em;text-align:left}
.ok{color:#2a7d2a}.failed{color:#b22}.thumbs img{margin:.3em;border:1px solid #ccc}
.legend span{display:inline-block;width:1em;height:.8em;margin:0 .3em 0 1em}
"""


def _table(header: list[str], rows: list[list[object]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>"
                   for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _reasons(status: pl.DataFrame) -> list[list[object]]:
    speaker = status.filter(~pl.col("kept")).group_by("drop_reason").len()
    pose = status.filter(pl.col("kept") & (pl.col("pose_kept") == False)).group_by(  # noqa: E712
        "pose_drop_reason").len()
    rows: list[list[object]] = [["speaker stage", r["drop_reason"], r["len"]]
                                for r in speaker.sort("drop_reason").iter_rows(named=True)]
    rows += [["pose stage", r["pose_drop_reason"], r["len"]]
             for r in pose.sort("pose_drop_reason").iter_rows(named=True)]
    return rows


def _people(poses: pl.DataFrame, clip_id: str, frame: int) -> dict[str, np.ndarray]:
    rows = poses.filter((pl.col("clip_id") == clip_id) & (pl.col("frame") == frame))
    return {r["role"]: np.asarray(r["keypoints_2d"], np.float32).reshape(N_KEYPOINTS, 2)
            for r in rows.iter_rows(named=True)}


def _video_section(settings: Settings, show: str, video: dict, status: pl.DataFrame,
                   out: Path, config: ReportConfig) -> tuple[str, int]:
    """One video's section of the page and how many pictures it wrote."""
    images = 0
    video_id = video["video_id"]
    vid = html.escape(video_id)
    mine = status.filter(pl.col("video_id") == video_id).sort("clip_index")
    ok = video["status"] == "ok"
    verdict = ('<span class="ok">ok</span>' if ok else
               f'<span class="failed">failed: {html.escape(video["error"] or "")}</span>')
    part = [f'<h2 id="{vid}">{vid}</h2>',
            f"<p>{html.escape(video['title'] or '')} &middot; {verdict} &middot; "
            f"{(video['duration_s'] or 0):.1f} s &middot; {mine.height} clips, "
            f"{int(mine['usable'].sum()) if mine.height else 0} usable</p>"]
    if mine.height:
        part.append(timeline_svg(mine, video["duration_s"] or 0.0))
        reasons = _reasons(mine)
        part.append(_table(["stage", "drop reason", "clips"], reasons) if reasons
                    else "<p>No clip dropped.</p>")
    poses = io.read("poses", settings, show=show, video_id=video_id)
    if mine.filter(pl.col("pose_kept").is_not_null()).height:
        visibility = {} if poses.height == 0 else dict(
            poses.group_by("clip_id").agg(pl.col("visibility").arr.mean().mean())
            .iter_rows())
        figure = out / f"quality-{video_id}.png"
        quality_figure(mine, visibility, figure)
        images += 1
        part.append(f'<p><img src="{html.escape(figure.name)}" alt="pose quality of '
                    f'{vid}"></p>')
    media = _media_path(settings, video["media_path"]) if ok else None
    kept = mine.filter(pl.col("usable"))
    thumbs = []
    if media and poses.height:
        step = max(1, kept.height // max(config.thumbnails_per_video, 1))
        for clip in kept[::step].head(config.thumbnails_per_video).iter_rows(named=True):
            frames = poses.filter(pl.col("clip_id") == clip["clip_id"])["frame"].sort()
            if frames.is_empty():
                continue
            frame = int(frames[len(frames) // 2])
            name = f"thumb-{clip['clip_id']}-{frame:06d}.jpg"
            if write_thumbnail(media, frame, _people(poses, clip["clip_id"], frame),
                               out / name, config.thumbnail_width):
                images += 1
                thumbs.append(f'<img src="{html.escape(name)}" width="'
                              f'{config.thumbnail_width // 2}" alt="{html.escape(name)}" '
                              f'title="{html.escape(clip["clip_id"])}, frame {frame}">')
    if thumbs:
        part.append('<div class="thumbs">' + "".join(thumbs) + "</div>")
    return "\n".join(part), images


def write_dataset_report(show: str, settings: Settings,
                         config: ReportConfig = ReportConfig()) -> ReportResult:
    """Write `<data root>/reports/<show>/index.html` and its pictures (module docstring)."""
    out = report_dir(settings, show)
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.jpg"):
        old.unlink()
    videos = io.read("videos", settings, show=show).sort("video_id")
    status = views.clip_status(settings).filter(pl.col("show") == show).collect()
    images = 0
    sections = []
    for video in videos.iter_rows(named=True):
        try:
            section, pictured = _video_section(settings, show, video, status, out, config)
        except Exception as exc:  # noqa: BLE001 - a picture that fails never fails the build
            log.warning("dataset report %s: video %s not pictured: %s", show, video["video_id"],
                        exc)
            section, pictured = (f'<h2>{html.escape(video["video_id"])}</h2><p class="failed">'
                                 f"could not draw this video: {html.escape(str(exc))}</p>"), 0
        images += pictured
        sections.append(section)

    try:
        avatar = avatar_preview(settings, out)
    except Exception as exc:  # noqa: BLE001 - the preview never fails the build
        log.warning("dataset report %s: no avatar preview: %s", show, exc)
        avatar = None
    legend = "".join(f'<span style="background:{c}"></span>{r}' for r, c in COLOURS.items())
    counts = [["videos", videos.height], ["failed videos",
                                         int((videos["status"] != "ok").sum()) if videos.height
                                         else 0],
              ["clips", status.height], ["usable clips", int(status["usable"].sum())
                                         if status.height else 0]]
    avatar_html = (f'<video src="{avatar.name}" controls muted loop playsinline width="480">'
                   "</video>" if avatar else
                   "<p>No avatar video yet: run <code>gesturebot synthesize</code>.</p>")
    page = (f'<!doctype html><html lang="en"><head><meta charset="utf-8"><title>gesturebot '
            f"dataset report: {html.escape(show)}</title><style>{_CSS}</style></head><body>"
            f"<h1>Dataset report: {html.escape(show)}</h1>{_table(['', 'count'], counts)}"
            f'<p class="legend">Timeline:{legend} (faded: dropped)</p>'
            f"<h2>Avatar preview</h2>{avatar_html}" + "".join(sections) + "</body></html>")
    index = out / "index.html"
    temp = out / f".tmp-{os.getpid()}-index.html"
    temp.write_text(page, encoding="utf-8")
    temp.replace(index)
    if avatar is None:
        (out / "avatar.webm").unlink(missing_ok=True)
    files.publish(settings, out)  # an object-store root: the report lives on the store
    log.info("dataset report for %s: %s (%d videos, %d images)", show, index, videos.height,
             images)
    return ReportResult(show, str(index), videos.height, images, avatar is not None)


# --- the Prefect task -------------------------------------------------------------------------


@task(name="dataset_report", retries=1, retry_delay_seconds=[5], retry_condition_fn=transient_only,
      **stage_cache(tables={t: ("show",) for t in ("videos", "clips", "words", "clip_poses",
                                                   "poses")}))
def dataset_report(show: str, settings: Settings,
                   config: ReportConfig = ReportConfig()) -> ReportResult:
    """Stage: the show's HTML report, linked from a Prefect artifact on the run.

    Cached on the show's tables: rewritten whenever a build changed them.
    """
    from prefect.artifacts import create_link_artifact

    result = write_dataset_report(show, settings, config)
    create_link_artifact(
        key="dataset-report-" + re.sub(r"[^a-z0-9-]+", "-", show.lower()),
        link=Path(result.path).resolve().as_uri(), link_text=f"dataset report: {show}",
        description=(f"{result.videos} videos, {result.images} pictures, avatar preview: "
                     f"{'yes' if result.has_avatar else 'not yet'}; open {result.path}"))
    return result
