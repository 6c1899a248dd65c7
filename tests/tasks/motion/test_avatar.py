"""Avatar renderer: projection, what appears where in the image, depth order, video files."""

from __future__ import annotations

import av
import numpy as np
import pytest
from PIL import Image

from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.skeleton import SKELETON
from tasks.gesture.normalize import DEFAULT_BONE_LENGTHS, vectors_to_coordinates
from tasks.motion import avatar as A

CONFIG = A.RenderConfig()
CAM = CONFIG.camera
STYLE = CONFIG.style


def body(**overrides: tuple[float, float, float]) -> np.ndarray:
    """One frame of paper-frame coordinates (1, 12, 3): upright, arms down, overrides by name."""
    v = np.zeros((len(SKELETON), 3))
    defaults = {
        "chest": (0, 0, 1), "neck": (0, 0, 1), "head_top": (0, 0, 1),
        "left_shoulder": (1, 0, 0.1), "right_shoulder": (-1, 0, 0.1),
        "left_elbow": (0.1, 0, -1), "left_wrist": (0, -0.1, -1),
        "right_elbow": (-0.1, 0, -1), "right_wrist": (0, -0.1, -1),
        "left_hip": (0.5, 0, -1), "right_hip": (-0.5, 0, -1),
    }
    for name, direction in {**defaults, **overrides}.items():
        d = np.asarray(direction, dtype=float)
        v[SKELETON.index(name)] = d / np.linalg.norm(d)
    return vectors_to_coordinates(v[None], DEFAULT_BONE_LENGTHS)


def draw(k: np.ndarray) -> np.ndarray:
    return next(A.render_frames([A.Panel("t", k)], CONFIG))[CONFIG.title_height:]


def pixel_at(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    return image[int(round(uv[1])), int(round(uv[0]))].astype(int)


def near(colour: np.ndarray, reference: tuple[int, int, int], tol: int = 70) -> bool:
    return int(np.abs(colour - np.array(reference)).sum()) < tol


def test_projection_puts_the_left_side_right_up_up_and_near_bigger():
    origin = np.zeros(3)
    uv, depth = A.project(np.stack([origin, [0.2, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]), CAM)
    assert uv[0, 0] == pytest.approx(CAM.width / 2)
    assert depth[0] == pytest.approx(CAM.distance_m)
    assert uv[1, 0] > uv[0, 0]  # the person's left (+x) is on the image's right
    assert uv[2, 1] < uv[0, 1]  # up is up in the image
    assert depth[3] < depth[0]  # -y (where the person faces) is nearer the camera
    near_offset = A.project(np.array([0.2, -1.0, 0]), CAM)[0][0] - CAM.width / 2
    assert near_offset > uv[1, 0] - CAM.width / 2  # nearer things look bigger


def test_raised_arm_appears_above_the_shoulder_in_the_image():
    raised = body(left_elbow=(0.2, 0, 1), left_wrist=(0, 0, 1))
    image = draw(raised)
    uv, _ = A.project(raised[0], CAM)
    shoulder, elbow = uv[SKELETON.index("left_shoulder")], uv[SKELETON.index("left_elbow")]
    wrist = uv[SKELETON.index("left_wrist")]
    assert wrist[1] < shoulder[1] - 50 and elbow[1] < shoulder[1]
    assert near(pixel_at(image, wrist), STYLE.left)  # the hand is drawn where projected
    # midway between elbow and wrist, well above the shoulder, the arm's colour is there ...
    assert near(pixel_at(image, (elbow + wrist) / 2), STYLE.left)
    # ... and with the arm down, the same pixel is background
    down = draw(body())
    assert near(pixel_at(down, (elbow + wrist) / 2), STYLE.background, tol=10)
    assert not near(pixel_at(down, wrist), STYLE.left)


def test_depth_order_draws_the_nearer_part_on_top():
    # forearm folded across the front of the chest: it covers the torso's centre
    front = body(left_elbow=(0.3, -0.3, -1), left_wrist=(-1, -0.4, 0.2))
    behind = body(left_elbow=(0.3, 0.3, -1), left_wrist=(-1, 0.4, 0.2))
    for k, expect_arm in ((front, True), (behind, False)):
        uv, _ = A.project(k[0], CAM)
        wrist, elbow = uv[SKELETON.index("left_wrist")], uv[SKELETON.index("left_elbow")]
        colour = pixel_at(draw(k), (wrist + elbow) / 2)
        torso_visible = not near(colour, STYLE.left, tol=120)
        assert torso_visible != expect_arm, f"arm in front={expect_arm}: pixel {colour}"


def sequence(n: int) -> np.ndarray:
    """A left-arm wave of n frames (ground-truth-like motion built in the test)."""
    phases = np.sin(np.linspace(0, 4 * np.pi, n))
    return np.concatenate([
        body(left_elbow=(1, 0, 0.2), left_wrist=(np.sin(p), -0.3, np.cos(p))) for p in phases])


def test_rendered_mp4_decodes_with_the_expected_frame_count(tmp_path):
    k = sequence(37)
    words = [A.Word("hello", 0.0, 0.4), A.Word("there", 0.5, 0.9)]
    result = A.render_video([A.Panel("ground truth", k), A.Panel("prediction", k[::-1])],
                            tmp_path / "v.mp4", CONFIG, words)
    assert result.n_frames == 37 and result.render_fps > 0
    with av.open(str(result.path)) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264"
        frames = list(container.decode(stream))
    assert len(frames) == 37
    assert (frames[0].width, frames[0].height) == (2 * CAM.width, result.height)
    assert result.height == CONFIG.title_height + CAM.height + CONFIG.caption_height


def test_gif_has_one_image_per_frame(tmp_path):
    result = A.render_video([A.Panel("avatar", sequence(12))], tmp_path / "v.gif", CONFIG)
    with Image.open(result.path) as gif:
        assert gif.n_frames == 12
        assert gif.info["duration"] == 40  # 25 fps


def test_captions_show_the_words_being_said_and_highlight_the_current_one():
    words = [A.Word("so", 0.0, 0.3), A.Word("big", 0.4, 0.8), A.Word("later", 5.0, 5.5)]
    shown, current = A._caption_line(words, 0.5, window_s=2.5)
    assert [w.text for w in shown] == ["so", "big"] and shown[current].text == "big"
    assert A._caption_line(words, 3.5, window_s=2.5) == ([], -1)  # a pause clears the bar
    frames = list(A.render_frames([A.Panel("a", sequence(30))], CONFIG, words))
    bar = CONFIG.title_height + CAM.height
    assert frames[12][bar:].max() > 200  # white/yellow text at t = 0.48 s
    assert frames[0][bar:].std() > 0 and frames[29][bar:].max() > 200  # still within window


def test_panels_of_different_lengths_hold_their_last_pose():
    long, short = sequence(10), sequence(4)
    frames = list(A.render_frames([A.Panel("a", long), A.Panel("b", short)], CONFIG))
    assert len(frames) == 10
    right = slice(CAM.width, 2 * CAM.width)
    assert np.array_equal(frames[5][:, right], frames[9][:, right])


def test_bad_inputs_are_refused():
    with pytest.raises(InputError, match="shape"):
        A.Panel("x", np.zeros((3, 36)))
    with pytest.raises(InputError, match="NaN"):
        A.Panel("x", np.full((2, 12, 3), np.nan))
    with pytest.raises(ConfigError, match="even"):
        A.CameraConfig(width=101)
    with pytest.raises(ConfigError, match=".mp4"):
        A.render_video([A.Panel("x", sequence(2))], "out.avi")
