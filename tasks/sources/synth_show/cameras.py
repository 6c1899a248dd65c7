"""How an episode is filmed: the two-shot, close-ups of one person, a split screen, with truth.

Real talk shows cut between cameras and, for remote guests, show each person in a panel of their
own (the conditions the pose stage's shot and layout handling is built for, paper IV-B). An
episode has one *view* per frame:

* ``TWO_SHOT``: the studio camera (both people, and a walk-on third person when there is one);
* ``HOST_CLOSE`` / ``GUEST_CLOSE``: the same studio, zoomed on one person (the other off camera);
* ``SPLIT``: a remote interview: the host's camera in the left half, the guest's in the right
  half, each person in a room of their own, a hard seam between the panels.

A view is one or more `Panel`s: a scene (camera, people drawn) rendered into columns
[x0, x0 + camera.width) of the frame. The ground truth of a person in a frame comes from the
panel of that frame's view that shows them (`panel_of`), so the truth is what was rendered.

`SynthShowConfig.camera_cuts` draws a schedule of shots (two-shot most of the time, close-ups of
the speaker now and then, cuts on the frame); `split_screen` shows every frame as a split screen.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from storage_schemas.core.skeleton import FPS
from storage_schemas.core.vocab import GUEST, HOST, ROLES
from tasks.sources.synth_show.body import CameraStyle, PersonStyle, SceneStyle, project, to_camera

TWO_SHOT, HOST_CLOSE, GUEST_CLOSE, SPLIT = 0, 1, 2, 3
VIEW_NAMES = ("two-shot", "close-up host", "close-up guest", "split screen")
# the pose stage's layout of each view (clip_poses.layout, tasks/pose/layout.py)
LAYOUT_OF_VIEW = ("two-shot", "close-up", "close-up", "split screen")
# A zoom on one person: shoulders ~0.25 of the frame width (a two-shot: ~0.11).
CLOSE_UP_ZOOM = 2.2
# A remote guest sits this far from their own camera (a panel shows head to hips).
PANEL_DEPTH_M = 2.6
SHOT_S = (2.0, 6.0)  # length of one camera shot when the episode cuts
CLOSE_UP_SHARE = 0.6  # of the shots after a two-shot, this share are close-ups of the speaker


@dataclass(frozen=True)
class Panel:
    """A scene rendered into frame columns [x0, x0 + scene.camera.width)."""

    scene: SceneStyle
    x0: int
    code: int  # storage_schemas.poses.PANELS index: 0 full frame, 1 left, 2 right


@dataclass(frozen=True)
class Views:
    """Per view code, the panels that make up its picture; per frame, the view."""

    panels: tuple[tuple[Panel, ...], ...]
    schedule: np.ndarray  # (frames,) int8 view code
    width: int  # the frame width in pixels

    def panel_of(self, view: int, role: str) -> Panel:
        """The panel of `view` that shows `role` (for close-ups: the one full-frame panel)."""
        for panel in self.panels[view]:
            if role in panel.scene.roles:
                return panel
        return self.panels[view][0]

    def cuts(self) -> np.ndarray:
        """Frames where a new shot starts (the view changes), frame 0 left out."""
        return np.flatnonzero(np.diff(self.schedule.astype(np.int16)) != 0) + 1


def _aimed(camera: CameraStyle, target: np.ndarray, zoom: float) -> CameraStyle:
    """The studio camera turned (yaw) toward `target` (world point) and zoomed by `zoom`."""
    zoomed = replace(camera, focal_px=camera.focal_px * zoom)
    best, best_error = zoomed, np.inf
    for sign in (-1.0, 1.0):
        centre = np.asarray(camera.centre)
        yaw = sign * float(np.arctan2(target[0] - centre[0], target[2] - centre[2]))
        tried = replace(zoomed, yaw=yaw)
        u, v = project(tried, to_camera(tried, target[None]))[0]
        error = abs(u - camera.width / 2)
        if error < best_error:
            best, best_error = tried, error
    # level the camera on the chest: half of the frame above it, half below
    centre = np.asarray(camera.centre)
    pitch = float(np.arctan2(target[1] - centre[1], target[2] - centre[2]))
    return replace(best, pitch=pitch)


def close_up_scene(scene: SceneStyle, role: str) -> SceneStyle:
    """The studio zoomed on one person (chest centred); the other is off camera."""
    person = scene.person(role)
    chest = np.asarray(person.position) + np.array([0.0, -0.5 * person.scale, 0.0])
    u = project(scene.camera, to_camera(scene.camera, chest[None]))[0, 0]
    shift = (u - scene.camera.width / 2) / (scene.camera.width / 2)
    # a close-up camera stands elsewhere on the set: the backdrop behind the person is the
    # magnified part behind them, in the darker light of that side of the studio
    return replace(scene, camera=_aimed(scene.camera, chest, CLOSE_UP_ZOOM), third=None,
                   backdrop=(CLOSE_UP_ZOOM, shift, 0.7))


def panel_scene(scene: SceneStyle, role: str, rng: np.random.Generator) -> SceneStyle:
    """One person in a room of their own, facing their own camera (half the frame wide)."""
    person = scene.person(role)
    alone = replace(person, position=(rng.uniform(-0.05, 0.05), rng.uniform(-0.03, 0.03),
                                      PANEL_DEPTH_M + rng.uniform(-0.1, 0.1)),
                    yaw=float(np.radians(rng.uniform(-8, 8))))
    camera = replace(scene.camera, centre=(0.0, -rng.uniform(0.50, 0.60), 0.0),
                     width=scene.camera.width // 2, yaw=float(np.radians(rng.uniform(-2, 2))))
    wall = tuple(float(np.clip(c + rng.uniform(-0.15, 0.15), 0.05, 0.95)) for c in scene.wall)
    other = replace(scene.person(GUEST if role == HOST else HOST),
                    position=(9.0, 0.0, 9.0))  # nowhere near the camera (not drawn anyway)
    people = dict(zip(ROLES, (alone, other) if role == HOST else (other, alone), strict=True))
    return replace(scene, camera=camera, wall=wall, roles=(role,), third=None, **people)


def draw_views(scene: SceneStyle, n_frames: int, speaker_at: np.ndarray, camera_cuts: bool,
               split_screen: bool, rng: np.random.Generator) -> Views:
    """The episode's views and its per-frame schedule.

    speaker_at: (frames,) 0 host, 1 guest, -1 nobody speaking (close-ups show the speaker).
    """
    width = scene.camera.width
    full = (Panel(scene, 0, 0),)
    host_panel = Panel(panel_scene(scene, HOST, rng), 0, 1)
    guest_panel = Panel(panel_scene(scene, GUEST, rng), width // 2, 2)
    panels = (full, (Panel(close_up_scene(scene, HOST), 0, 0),),
              (Panel(close_up_scene(scene, GUEST), 0, 0),), (host_panel, guest_panel))
    schedule = np.full(n_frames, SPLIT if split_screen else TWO_SHOT, np.int8)
    if camera_cuts and not split_screen:
        start, previous = 0, TWO_SHOT
        while start < n_frames:
            length = int(round(rng.uniform(*SHOT_S) * FPS))
            stop = min(n_frames, start + length)
            # the first shot is the two-shot; after a two-shot, often a close-up of whoever
            # speaks most in it; after a close-up, back to the two-shot
            if start and previous == TWO_SHOT and rng.uniform() < CLOSE_UP_SHARE:
                talking = speaker_at[start:stop]
                talking = talking[talking >= 0]
                who = int(np.bincount(talking, minlength=2).argmax()) if len(talking) else 0
                schedule[start:stop] = HOST_CLOSE if who == 0 else GUEST_CLOSE
            previous = int(schedule[start])
            start = stop
    return Views(panels, schedule, width)


def person_places(scene: SceneStyle) -> dict[str, PersonStyle]:
    """The people drawn in a scene, by role."""
    out = {role: scene.person(role) for role in scene.roles}
    if scene.third is not None:
        out["third"] = scene.third
    return out
