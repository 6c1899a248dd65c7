"""Avatar renderer (paper VI-A): keypoint sequences -> a capsule body on video (mp4 or GIF).

The body is drawn with OpenCV, not ray-traced: capsule bones (thick anti-aliased lines, whose
ends OpenCV rounds), a filled torso, hands and an elliptic head, projected with a pinhole camera
and painted far-to-near (painter's algorithm), shaded by depth. That renders hundreds of frames
per second on one core (docs/design.md), so a video is limited by the H.264 encoder, not by drawing.

Input is keypoint coordinates in the paper's frame (z up, the person facing -y; belly at the
origin, as `tasks.gesture.normalize.vectors_to_coordinates` returns them). The camera stands
in front
of the person (at -y) looking along +y, so the person's left (+x) appears on the image's right,
as in a mirror-free front view of a talk-show guest.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.skeleton import FPS, N_KEYPOINTS, SKELETON

log = logging.getLogger(__name__)

Colour = tuple[int, int, int]  # RGB
SHIFT = 4  # OpenCV fixed-point bits: sub-pixel positions keep slow motion from jittering
_ONE = 1 << SHIFT
VIDEO_SUFFIXES = (".mp4", ".gif")


@dataclass(frozen=True)
class CameraConfig:
    """A pinhole camera in front of the person, looking at the body along +y.

    distance_m: camera-to-belly distance; long enough that perspective is gentle (a talk-show
        shot), short enough that near/far arms differ visibly in size.
    view_height_m: height of the world visible at the belly's depth; 1.5 m fits hips to raised
        hands at DEFAULT_BONE_LENGTHS (belly at 0, hips ~-0.25 m, head top ~0.55 m, raised
        hands ~1.0 m) with a margin.
    centre_z_m: height the image centre looks at.
    """

    width: int = 360
    height: int = 400
    distance_m: float = 3.0
    view_height_m: float = 1.5
    centre_z_m: float = 0.3

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16 or self.width % 2 or self.height % 2:
            raise ConfigError(
                f"CameraConfig {self.width}x{self.height}: use even sizes >= 16 (H.264 4:2:0)")
        if self.distance_m <= 0 or self.view_height_m <= 0:
            raise ConfigError("CameraConfig distance_m and view_height_m must be > 0")

    @property
    def focal_px(self) -> float:
        return self.height * self.distance_m / self.view_height_m


@dataclass(frozen=True)
class AvatarStyle:
    """Colours (RGB) and body thickness (metres) of the avatar."""

    background: Colour = (238, 236, 230)
    outline: Colour = (45, 45, 50)
    torso: Colour = (96, 112, 140)
    left: Colour = (226, 122, 58)  # the person's left arm (image right)
    right: Colour = (58, 138, 204)
    head: Colour = (236, 198, 166)
    upper_arm_radius_m: float = 0.045
    forearm_radius_m: float = 0.038
    neck_radius_m: float = 0.045
    hand_radius_m: float = 0.045
    head_width_ratio: float = 0.8  # head width / head length (neck -> head top)
    outline_px: int = 2
    depth_shading: float = 0.5  # brightness change per metre of depth from the belly


# White and grey, like Pepper: for a panel that shows the robot's retargeted pose.
ROBOT_STYLE = AvatarStyle(torso=(246, 246, 248), left=(196, 202, 214), right=(172, 182, 200),
                          head=(250, 250, 252), upper_arm_radius_m=0.035,
                          forearm_radius_m=0.03, neck_radius_m=0.04, hand_radius_m=0.035,
                          head_width_ratio=1.1)


@dataclass(frozen=True)
class RenderConfig:
    """Everything a video needs besides the motion."""

    camera: CameraConfig = field(default_factory=CameraConfig)
    style: AvatarStyle = field(default_factory=AvatarStyle)
    fps: float = FPS
    caption_height: int = 44
    title_height: int = 26
    caption_window_s: float = 2.5  # words shown: the current one and those of the last seconds

    def __post_init__(self) -> None:
        if self.fps <= 0:
            raise ConfigError(f"RenderConfig.fps={self.fps} must be > 0")
        if self.caption_height % 2 or self.title_height % 2:
            raise ConfigError("RenderConfig caption/title heights must be even (H.264 4:2:0)")


@dataclass(frozen=True)
class Panel:
    """One body in the video: a title ("ground truth", "listener") and (T, 12, 3) keypoints."""

    title: str
    keypoints: np.ndarray
    style: AvatarStyle | None = None  # None: the render config's style

    def __post_init__(self) -> None:
        k = np.asarray(self.keypoints)
        if k.ndim != 3 or k.shape[1:] != (N_KEYPOINTS, 3) or k.shape[0] == 0:
            raise InputError(
                f"panel {self.title!r}: keypoints must have shape (T, {N_KEYPOINTS}, 3) with "
                f"T >= 1, got {k.shape}; build them with "
                "tasks.gesture.normalize.vectors_to_coordinates"
            )
        if not np.isfinite(k).all():
            raise InputError(f"panel {self.title!r}: keypoints hold NaN/inf")


@dataclass(frozen=True)
class Word:
    """A caption word and when it is said (seconds from the video's start)."""

    text: str
    start_s: float
    end_s: float


@dataclass(frozen=True)
class RenderResult:
    path: Path
    n_frames: int
    width: int
    height: int
    render_fps: float  # frames drawn per second (drawing only)
    seconds: float  # wall time of drawing + encoding


def project(keypoints: np.ndarray, camera: CameraConfig) -> tuple[np.ndarray, np.ndarray]:
    """Paper-frame points (..., 3) -> pixel coordinates (..., 2) and depth along the view (...)."""
    k = np.asarray(keypoints, dtype=np.float64)
    depth = k[..., 1] + camera.distance_m
    safe = np.maximum(depth, 1e-3)  # a point behind the camera would flip; pin it to the lens
    f = camera.focal_px
    u = camera.width / 2 + f * k[..., 0] / safe
    v = camera.height / 2 - f * (k[..., 2] - camera.centre_z_m) / safe
    return np.stack([u, v], axis=-1), depth


_I = {name: SKELETON.index(name) for name in SKELETON.names}
_ARM_BONES = (
    ("left_shoulder", "left_elbow", "left", "upper_arm_radius_m"),
    ("left_elbow", "left_wrist", "left", "forearm_radius_m"),
    ("right_shoulder", "right_elbow", "right", "upper_arm_radius_m"),
    ("right_elbow", "right_wrist", "right", "forearm_radius_m"),
)
_TORSO = ("left_shoulder", "right_shoulder", "right_hip", "left_hip")


def _shade(colour: Colour, depth: float, reference: float, amount: float) -> Colour:
    factor = float(np.clip(1.0 - amount * (depth - reference), 0.55, 1.25))
    return tuple(int(min(255, c * factor)) for c in colour)  # type: ignore[return-value]


def _fixed(point: np.ndarray) -> tuple[int, int]:
    return int(round(point[0] * _ONE)), int(round(point[1] * _ONE))


def draw_body(image: np.ndarray, keypoints: np.ndarray, camera: CameraConfig,
              style: AvatarStyle) -> None:
    """Draw one body (12, 3) into `image` (H, W, 3) uint8 RGB, in place, far parts first."""
    uv, depth = project(keypoints, camera)
    f = camera.focal_px
    reference = camera.distance_m
    primitives: list[tuple[float, str, tuple]] = []
    torso_idx = [_I[n] for n in _TORSO]
    primitives.append((float(depth[torso_idx].mean()) + 0.05, "torso", (torso_idx,)))
    neck = (_I["chest"], _I["neck"])
    primitives.append((float(depth[list(neck)].mean()), "bone",
                       (*neck, style.torso, style.neck_radius_m)))
    for a, b, side, radius in _ARM_BONES:
        colour = style.left if side == "left" else style.right
        ia, ib = _I[a], _I[b]
        primitives.append((float((depth[ia] + depth[ib]) / 2), "bone",
                           (ia, ib, colour, getattr(style, radius))))
    for side in ("left", "right"):
        wrist = _I[f"{side}_wrist"]
        colour = style.left if side == "left" else style.right
        primitives.append((float(depth[wrist]) - 1e-3, "hand", (wrist, colour)))
    primitives.append((float(depth[[_I["neck"], _I["head_top"]]].mean()), "head", ()))
    primitives.sort(key=lambda p: -p[0])  # painter's algorithm: farthest first

    outline = style.outline
    for d, kind, args in primitives:
        if kind == "torso":
            (idx,) = args
            points = np.array([_fixed(uv[i]) for i in idx], dtype=np.int32)
            colour = _shade(style.torso, d, reference, style.depth_shading)
            cv2.fillConvexPoly(image, points, colour, cv2.LINE_AA, SHIFT)
            cv2.polylines(image, [points], True, outline, style.outline_px, cv2.LINE_AA, SHIFT)
        elif kind == "bone":
            ia, ib, colour, radius = args
            width = max(2, int(round(2 * f * radius / max(d, 1e-3))))
            p, q = _fixed(uv[ia]), _fixed(uv[ib])
            cv2.line(image, p, q, outline, width + 2 * style.outline_px, cv2.LINE_AA, SHIFT)
            cv2.line(image, p, q, _shade(colour, d, reference, style.depth_shading), width,
                     cv2.LINE_AA, SHIFT)
        elif kind == "hand":
            wrist, colour = args
            r = max(1.0, f * style.hand_radius_m / max(d, 1e-3))
            centre = _fixed(uv[wrist])
            cv2.circle(image, centre, int(round((r + style.outline_px) * _ONE)), outline, -1,
                       cv2.LINE_AA, SHIFT)
            cv2.circle(image, centre, int(round(r * _ONE)),
                       _shade(colour, d, reference, style.depth_shading), -1, cv2.LINE_AA, SHIFT)
        else:
            bottom, top = uv[_I["neck"]], uv[_I["head_top"]]
            axis = top - bottom
            length_px = float(np.hypot(*axis))
            length_m = float(np.linalg.norm(keypoints[_I["head_top"]] - keypoints[_I["neck"]]))
            half_len = max(2.0, length_px / 2)
            half_width = max(2.0, style.head_width_ratio * f * length_m / max(d, 1e-3) / 2)
            angle = float(np.degrees(np.arctan2(axis[1], axis[0])))
            centre = _fixed((bottom + top) / 2)
            colour = _shade(style.head, d, reference, style.depth_shading)
            for extra, fill in ((style.outline_px, outline), (0, colour)):
                axes = (int(round((half_len + extra) * _ONE)),
                        int(round((half_width + extra) * _ONE)))
                cv2.ellipse(image, centre, axes, angle, 0, 360, fill, -1, cv2.LINE_AA, SHIFT)


def _caption_line(words: Sequence[Word], t: float, window_s: float) -> tuple[list[Word], int]:
    """Words said up to time t within the window, and the index of the one being said (-1)."""
    shown = [w for w in words if w.start_s <= t and w.end_s >= t - window_s]
    current = next((i for i, w in enumerate(shown) if w.start_s <= t < w.end_s), -1)
    return shown, current


def _draw_caption(bar: np.ndarray, words: Sequence[Word], t: float, window_s: float) -> None:
    shown, current = _caption_line(words, t, window_s)
    font, scale, thickness, gap = cv2.FONT_HERSHEY_SIMPLEX, 0.6, 1, 8
    sizes = [cv2.getTextSize(w.text, font, scale, thickness)[0][0] for w in shown]
    width = bar.shape[1] - 2 * gap
    while shown and sum(sizes) + gap * (len(sizes) - 1) > width:  # drop the oldest words
        shown, sizes, current = shown[1:], sizes[1:], current - 1
    x = gap
    baseline = bar.shape[0] // 2 + 7
    for i, (word, size) in enumerate(zip(shown, sizes, strict=True)):
        colour = (255, 214, 64) if i == current else (235, 235, 235)
        cv2.putText(bar, word.text, (x, baseline), font, scale, colour, thickness + (i == current),
                    cv2.LINE_AA)
        x += size + gap


def render_frames(panels: Sequence[Panel], config: RenderConfig | None = None,
                  words: Sequence[Word] = ()) -> Iterator[np.ndarray]:
    """Side-by-side panels (ground truth | prediction; listener | speaker) as RGB frames.

    Panels of different lengths hold their last pose until the longest ends. A title strip
    tops each panel; a caption bar under all of them shows the words being said.
    """
    config = config or RenderConfig()
    if not panels:
        raise InputError("render: no panels to draw")
    cam, style = config.camera, config.style
    n_frames = max(p.keypoints.shape[0] for p in panels)
    panel_h = config.title_height + cam.height
    height = panel_h + (config.caption_height if words else 0)
    width = cam.width * len(panels)
    canvas = np.empty((height, width, 3), dtype=np.uint8)
    template = np.empty_like(canvas)
    template[:] = style.background
    template[panel_h:] = (32, 32, 36)
    for i, panel in enumerate(panels):
        x0 = i * cam.width
        template[:config.title_height, x0:x0 + cam.width] = (210, 207, 200)
        cv2.putText(template, panel.title, (x0 + 8, config.title_height - 8),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.55, (40, 40, 40), 1, cv2.LINE_AA)
        if i:
            template[:panel_h, x0] = (180, 178, 172)
    for t in range(n_frames):
        np.copyto(canvas, template)
        for i, panel in enumerate(panels):
            k = panel.keypoints[min(t, panel.keypoints.shape[0] - 1)]
            x0 = i * cam.width
            view = canvas[config.title_height:panel_h, x0:x0 + cam.width]
            draw_body(view, k, cam, panel.style or style)
        if words:
            _draw_caption(canvas[panel_h:], words, t / config.fps, config.caption_window_s)
        yield canvas.copy()


def write_mp4(frames: Iterable[np.ndarray], path: Path, fps: float) -> int:
    """Encode RGB frames as H.264 (yuv420p) in an mp4 with PyAV; returns the frame count."""
    import av

    count = 0
    with av.open(str(path), mode="w") as container:
        stream = container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1000))
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": "20", "preset": "veryfast"}
        for frame in frames:
            if count == 0:
                stream.height, stream.width = frame.shape[:2]
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                container.mux(packet)
            count += 1
        for packet in stream.encode():
            container.mux(packet)
    return count


def write_gif(frames: Iterable[np.ndarray], path: Path, fps: float) -> int:
    """Write RGB frames as a looping GIF with Pillow; returns the frame count."""
    from PIL import Image

    # The avatar has few flat colours: a fast octree palette without dithering keeps them clean
    # and is ~5x faster than Pillow's default median-cut conversion.
    images = [Image.fromarray(f).quantize(colors=128, method=Image.Quantize.FASTOCTREE,
                                          dither=Image.Dither.NONE) for f in frames]
    if not images:
        raise InputError(f"{path}: no frames to write")
    # GIF stores delays in centiseconds: 25 fps (40 ms) is exact, other rates round.
    images[0].save(path, save_all=True, append_images=images[1:],
                   duration=int(round(1000 / fps)), loop=0, optimize=False)
    return len(images)


class _Timed:
    """Wraps the frame iterator to time the drawing apart from the encoding."""

    def __init__(self, frames: Iterator[np.ndarray]) -> None:
        self.frames, self.seconds, self.count = frames, 0.0, 0

    def __iter__(self) -> Iterator[np.ndarray]:
        while True:
            start = time.perf_counter()
            try:
                frame = next(self.frames)
            except StopIteration:
                return
            self.seconds += time.perf_counter() - start
            self.count += 1
            yield frame


def render_video(panels: Sequence[Panel], path: str | Path, config: RenderConfig | None = None,
                 words: Sequence[Word] = ()) -> RenderResult:
    """Render panels (+ captions) to `path`: .mp4 (H.264, PyAV) or .gif (Pillow)."""
    config = config or RenderConfig()
    out = Path(path)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise ConfigError(f"avatar video {out}: use one of {VIDEO_SUFFIXES}")
    out.parent.mkdir(parents=True, exist_ok=True)
    timed = _Timed(render_frames(panels, config, words))
    start = time.perf_counter()
    writer = write_mp4 if out.suffix.lower() == ".mp4" else write_gif
    n = writer(timed, out, config.fps)
    seconds = time.perf_counter() - start
    cam = config.camera
    height = config.title_height + cam.height + (config.caption_height if words else 0)
    render_fps = timed.count / timed.seconds if timed.seconds > 0 else float("inf")
    log.info("avatar: %d frames -> %s (%.0f frames/s drawn)", n, out, render_fps)
    return RenderResult(path=out, n_frames=n, width=cam.width * len(panels), height=height,
                        render_fps=render_fps, seconds=seconds)
