"""Two-person and one-person test videos made from real photos (written to tmp, never committed).

Until the Synth Show generator lands, the pose stage's integration tests and benchmark need a
video with two real people: basketball2.png (OpenCV sample data, two people side by side) is
cropped to 16:9 and each half is moved independently by a few pixels per frame, so the video has
real motion (no "still picture") and the tracker sees two independently moving people.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator
from pathlib import Path

import av
import cv2
import numpy as np

from tests.helpers import shared_fixture

# basketball2 is 640x480; rows 20..380 keep both heads and torsos in a 16:9 frame.
CROP_ROWS = (20, 380)
SPLIT_X = 320  # between the two people


@functools.cache
def _basketball() -> np.ndarray:
    grey = cv2.imread(str(shared_fixture("images/basketball2.png")), cv2.IMREAD_GRAYSCALE)
    return cv2.cvtColor(grey[CROP_ROWS[0]:CROP_ROWS[1]], cv2.COLOR_GRAY2RGB)


def basketball_frame(index: int, width: int, height: int) -> np.ndarray:
    """Frame `index` (RGB, height x width): both halves shifted on their own small sinusoids."""
    base = _basketball()
    out = base.copy()
    for lo, hi, phase in ((0, SPLIT_X, 0.0), (SPLIT_X, base.shape[1], 1.7)):
        dx = 4.0 * math.sin(2 * math.pi * index / 50 + phase)
        dy = 3.0 * math.sin(2 * math.pi * index / 35 + phase)
        shift = np.float32([[1, 0, dx], [0, 1, dy]])
        moved = cv2.warpAffine(base, shift, (base.shape[1], base.shape[0]),
                               borderMode=cv2.BORDER_REPLICATE)
        out[:, lo:hi] = moved[:, lo:hi]
    return cv2.resize(out, (width, height), interpolation=cv2.INTER_LINEAR)


def astronaut_frame(index: int, width: int, height: int) -> np.ndarray:
    """One person (skimage astronaut) centred on a grey 16:9 canvas, drifting slowly."""
    from skimage import data

    person = cv2.resize(data.astronaut(), (height, height))
    canvas = np.full((height, width, 3), 90, dtype=np.uint8)
    x0 = (width - height) // 2 + int(round(6 * math.sin(2 * math.pi * index / 40)))
    canvas[:, x0:x0 + height] = person
    return canvas


def write_video(path: Path, frames: Iterator[np.ndarray], fps: int = 25) -> Path:
    """Encode RGB frames as H.264 yuv420p mp4 (PyAV's bundled libx264)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = None
        for rgb in frames:
            if stream is None:
                stream = container.add_stream("libx264", rate=fps)
                stream.width, stream.height = rgb.shape[1], rgb.shape[0]
                stream.pix_fmt = "yuv420p"
                stream.options = {"preset": "veryfast", "crf": "23"}
            for packet in stream.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")):
                container.mux(packet)
        assert stream is not None, "no frames to write"
        for packet in stream.encode():
            container.mux(packet)
    return path


def two_person_video(path: Path, seconds: float, width: int = 640, height: int = 360,
                     fps: int = 25, one_person_from_s: float | None = None) -> Path:
    """basketball2 in motion; from `one_person_from_s` on, the astronaut alone instead."""
    def frames() -> Iterator[np.ndarray]:
        for i in range(int(round(seconds * fps))):
            alone = one_person_from_s is not None and i / fps >= one_person_from_s
            yield (astronaut_frame if alone else basketball_frame)(i * 25 // fps, width, height)
    return write_video(path, frames(), fps)


def register_video(settings, show: str, video_id: str, media: Path,
                   turns: list[tuple[float, float, str]] | None = None) -> None:
    """Write the `videos` row and (given speaker turns) the `clips` rows the pose stage reads."""
    import datetime as dt
    import hashlib

    from storage_schemas import io

    with av.open(str(media)) as container:
        stream = container.streams.video[0]
        duration = float(container.duration or 0) / 1e6
        fps = float(stream.average_rate or 25)
        width, height = stream.codec_context.width, stream.codec_context.height
    io.write_partition("videos", [{
        "show": show, "video_id": video_id, "source": str(media), "source_kind": "local",
        "status": "ok", "error": None, "title": video_id, "media_path": str(media),
        "sha256": hashlib.sha256(media.read_bytes()).hexdigest(),
        "size_bytes": media.stat().st_size, "duration_s": duration, "fps": fps,
        "width": width, "height": height, "has_audio": False, "captions_path": None,
        "captions_format": None, "info_path": None, "attempts": 1,
        "ingested_at": dt.datetime(2026, 1, 1, tzinfo=dt.UTC),
    }], settings, show=show)
    if turns is None:
        return
    io.write_partition("clips", [{
        "show": show, "video_id": video_id, "clip_id": f"{video_id}-c{i:04d}", "clip_index": i,
        "start_s": start, "end_s": end, "speaker": speaker, "confidence": 0.9,
        "source": "estimated", "kept": True, "drop_reason": None,
    } for i, (start, end, speaker) in enumerate(turns)], settings, show=show, video_id=video_id)


def estimate_episode(files, truth, config, tables: tuple[str, ...] = ()):
    """A Synth Show episode (`files`, its `truth`) through the pose stage in a fresh data root,
    its candidate clips taken from the truth: (the stage's result, {table: rows} of `tables`
    read back for the episode), for the pose benchmarks."""
    import tempfile

    from storage_schemas import io
    from storage_schemas.core.settings import Settings
    from tasks.pose.stage import estimate_video_poses
    from tasks.sources.synth_show.tables import clip_rows

    with tempfile.TemporaryDirectory() as root:
        settings = Settings(data_root=root)
        register_video(settings, "bench", files.video_id, files.video)
        io.write_partition("clips", clip_rows(truth, "bench"), settings, show="bench",
                           video_id=files.video_id)
        result = estimate_video_poses("bench", files.video_id, settings, config)
        return result, {name: io.read(name, settings, show="bench", video_id=files.video_id)
                        for name in tables}
