"""Stage `synthesize` (paper VI-A): a scene -> avatar video + Pepper timeline + report.

A scene (tasks/motion/scene.py; where scenes come from: tasks/motion/scenes.py) is one or more
motions shown side by side (ground truth | prediction; speaker | listener) with the words being
said. One motion drives the robot: the prediction when there is one, else the first. What is
written to the output folder:

* ``avatar.mp4`` (or ``.gif``): the panels, titled, with captions (tasks/motion/avatar.py) and,
  in the mp4, the words spoken at their times (tasks/motion/soundtrack.py),
  and a last panel drawing Pepper as the timeline moves it (joint limits and key-frame
  interpolation included), so the robot's version can be judged beside the motion it was asked
  to follow;
* ``pepper_timeline.json``: ALMotion.angleInterpolation arguments, validated against Pepper's
  limits and speed limits (tasks/pepper/);
* ``report.json``: how far the (clamped) robot is from the requested directions, per chain and
  per frame, and the error the key-frame rate causes at each measured rate (paper: 1 in 10).
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

from prefect import get_run_logger, task
from prefect.cache_policies import NO_CACHE

from storage_schemas import layout
from storage_schemas.core.errors import ConfigError
from storage_schemas.core.settings import Settings
from tasks.gesture.normalize import vectors_to_coordinates
from tasks.motion.avatar import ROBOT_STYLE, Panel, RenderConfig, render_video
from tasks.motion.scene import Scene
from tasks.motion.soundtrack import add_audio, speak_words
from tasks.pepper import (
    KeyRateError,
    NaoqiRobot,
    RetargetConfig,
    Robot,
    TimelineConfig,
    build_timeline,
    key_rate_error,
    pepper_keypoints,
    retarget,
    timeline_angles,
)

log = logging.getLogger(__name__)

VIDEO_FORMATS = ("mp4", "gif")
VIDEO_NAME, TIMELINE_NAME, REPORT_NAME = "avatar", "pepper_timeline.json", "report.json"


@dataclass(frozen=True)
class SynthesisConfig:
    """How a scene becomes files. key_rates: key-frame rates whose error is measured."""

    retarget: RetargetConfig = field(default_factory=RetargetConfig)
    timeline: TimelineConfig = field(default_factory=TimelineConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    video_format: str = "mp4"
    key_rates: tuple[int, ...] = (10, 5, 3)
    interpolation: str = "linear"
    # A last panel drawing Pepper as the timeline moves it (limits and key frames included).
    show_robot: bool = True
    # The words spoken by espeak-ng at their times, as the mp4's sound (tasks/motion/soundtrack.py).
    speech: bool = True

    def __post_init__(self) -> None:
        if self.video_format not in VIDEO_FORMATS:
            raise ConfigError(f"video_format {self.video_format!r}: use one of {VIDEO_FORMATS}")
        if any(k < 1 for k in self.key_rates):
            raise ConfigError(f"key_rates {self.key_rates} must all be >= 1")


@dataclass(frozen=True)
class SynthesisResult:
    """What `synthesize` wrote, and the headline numbers of its report."""

    video: Path
    timeline: Path
    report: Path
    n_frames: int
    render_fps: float
    key_rate_errors: tuple[KeyRateError, ...]
    has_speech: bool = False


# ---------------------------------------------------------------------------------------------
# The stage: scene -> files


def synthesize(scene: Scene, out_dir: str | Path, config: SynthesisConfig | None = None,
               robot: Robot | None = None) -> SynthesisResult:
    """Render the scene, retarget its robot motion to Pepper, write timeline and report."""
    config = config or SynthesisConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    driver = scene.robot_motion
    result = retarget(driver.vectors, config.retarget)
    timeline_config = config.timeline
    timeline = build_timeline(result.angles, timeline_config)
    timeline_path = timeline.write(out / TIMELINE_NAME)

    panels = [Panel(m.title, vectors_to_coordinates(m.vectors, m.lengths)) for m in scene.motions]
    if config.show_robot:
        robot_angles = timeline_angles(timeline, driver.vectors.shape[0], timeline_config.fps,
                                       config.interpolation)
        panels.append(Panel(f"Pepper (1/{timeline_config.key_every} keys)",
                            pepper_keypoints(robot_angles), ROBOT_STYLE))
    video = render_video(panels, out / f"{VIDEO_NAME}.{config.video_format}", config.render,
                         scene.words)
    has_speech = config.speech and config.video_format == "mp4" and bool(scene.words)
    if has_speech:
        samples, rate = speak_words(scene.words, video.n_frames / config.render.fps)
        add_audio(video.path, samples, rate)
    errors = tuple(key_rate_error(result, k, timeline_config.fps, config.interpolation)
                   for k in config.key_rates)
    report = {
        "scene": scene.name,
        "panels": [p.title for p in panels],
        "robot_motion": driver.title,
        "n_frames": int(driver.vectors.shape[0]),
        "fps": timeline_config.fps,
        "timeline": {"key_every": timeline_config.key_every,
                     "speed_fraction": timeline_config.speed_fraction,
                     "first_key_s": timeline_config.first_key_s,
                     "speed_limited": list(timeline.speed_limited), "valid": True},
        "deviation_deg": result.summary(),
        "key_rate_error_deg": [asdict(e) for e in errors],
        "avatar": {"path": video.path.name, "frames": video.n_frames,
                   "render_fps": round(video.render_fps, 1)},
        "words": [asdict(w) for w in scene.words],
        "per_frame": result.report(),
    }
    report_path = out / REPORT_NAME
    report_path.write_text(json.dumps(report, indent=1))
    if robot is not None:
        robot.play(timeline)
    return SynthesisResult(video=video.path, timeline=timeline_path, report=report_path,
                           n_frames=video.n_frames, render_fps=video.render_fps,
                           key_rate_errors=errors, has_speech=has_speech)


# No cache on this task: its outputs are files in a folder the caller names, and a cache hit
# would hand back paths that may since have been deleted; a scene renders in about a second.
@task(name="synthesize", retries=1, retry_delay_seconds=2, cache_policy=NO_CACHE)
def synthesize_task(scene: Scene, settings: Settings, name: str,
                    config: SynthesisConfig | None = None,
                    robot_url: str | None = None) -> SynthesisResult:
    """Avatar video + validated Pepper timeline + deviation report for one scene, written to
    `<data root>/synthesis/<name>/` (`name` a safe id)."""
    out_dir = layout.synthesis_dir(settings, name)
    logger = get_run_logger()
    result = synthesize(scene, str(out_dir), config,
                        NaoqiRobot(robot_url) if robot_url else None)
    worst = max((e.mean_vs_full_rate for e in result.key_rate_errors), default=0.0)
    logger.info("synthesized %s: %d frames at %.0f frames/s drawn; key-rate error up to %.2f deg",
                scene.name, result.n_frames, result.render_fps, worst)
    return result
