"""Numpy ray tracer for the Synth Show: ellipsoids, a z-buffer, Lambert + specular + rim light.

Every body part is an ellipsoid (centre, axes, radii) placed from `body.body_points`, so the
rendered person is the ground-truth person. A ray per pixel (x/z, y/z, 1) in camera coordinates
makes the ray parameter equal to the depth; each ellipsoid is only tested inside its projected
bounding box. The studio (wall, floor, chairs, table) is rendered once per episode into a colour
and depth layer that the people are composited over. `render_frames` also returns a per-pixel
person mask (0 nobody, 1 host, 2 guest) for tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from storage_schemas.core.vocab import GUEST, HOST, ROLES
from tasks.sources.synth_show.body import CameraStyle, PersonStyle, SceneStyle, body_points

MASK_IDS = {HOST: 1, GUEST: 2, "third": 3}
_LIGHT = np.array([-0.45, -0.65, -0.6])
_LIGHT = _LIGHT / np.linalg.norm(_LIGHT)
_FILL = np.array([0.6, -0.2, -0.75])
_FILL = _FILL / np.linalg.norm(_FILL)
_DARK = (0.06, 0.05, 0.05)
_WHITE = (0.93, 0.93, 0.92)
_LIPS = (0.35, 0.08, 0.08)


@dataclass(frozen=True)
class Ellipsoids:
    """A batch of ellipsoids in camera coordinates."""

    centres: np.ndarray  # (P, 3)
    to_unit: np.ndarray  # (P, 3, 3): M with |M (p - c)| = 1 on the surface
    radius: np.ndarray  # (P,) bounding radius
    colour: np.ndarray  # (P, 3)
    shine: np.ndarray  # (P,) specular weight
    owner: np.ndarray  # (P,) mask id


class _Builder:
    """Collects ellipsoids given in world coordinates; converts them to camera coordinates."""

    def __init__(self, camera: CameraStyle) -> None:
        self.rot = camera.rotation  # world-from-camera
        self.centre = np.asarray(camera.centre)
        self.items: list[tuple[np.ndarray, np.ndarray, np.ndarray, tuple, float, int]] = []

    def add(self, centre, axes, radii, colour, shine=0.15, owner=0) -> None:
        """axes: (3, 3) world directions as columns; radii: (3,) metres."""
        self.items.append((np.asarray(centre, float), np.asarray(axes, float),
                           np.asarray(radii, float), colour, shine, owner))

    def bone(self, a, b, radius, colour, shine=0.15, owner=0, extend=0.0) -> None:
        """An ellipsoid spanning the segment a-b (a limb), with round cross-section."""
        a, b = np.asarray(a, float), np.asarray(b, float)
        axis = b - a
        length = float(np.linalg.norm(axis))
        u = axis / max(length, 1e-9)
        helper = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        v = np.cross(u, helper)
        v /= np.linalg.norm(v)
        w = np.cross(u, v)
        self.add((a + b) / 2, np.stack([u, v, w], 1),
                 (length / 2 + extend, radius, radius), colour, shine, owner)

    def sphere(self, c, radius, colour, shine=0.15, owner=0) -> None:
        self.add(c, np.eye(3), (radius, radius, radius), colour, shine, owner)

    def build(self) -> Ellipsoids:
        centres, mats, radius, colours, shine, owner = [], [], [], [], [], []
        for c, axes, radii, colour, s, o in self.items:
            cam_axes = self.rot.T @ axes  # camera-from-world applied to the axes
            centres.append((c - self.centre) @ self.rot)
            mats.append(np.diag(1.0 / radii) @ cam_axes.T)
            radius.append(radii.max())
            colours.append(colour)
            shine.append(s)
            owner.append(o)
        return Ellipsoids(np.array(centres), np.array(mats), np.array(radius),
                          np.array(colours, float), np.array(shine), np.array(owner, np.uint8))


def person_ellipsoids(builder: _Builder, person: PersonStyle, points: dict, k: int) -> None:
    """Add one person's body (frame k of `points`) to `builder`."""
    s, owner = person.scale, MASK_IDS[person.role]
    p = {name: value[k] for name, value in points.items()}
    rt, rh = p["r_torso"], p["r_head"]
    skin, shirt, trousers, hair = person.skin, person.shirt, person.trousers, person.hair
    # Torso: chest and belly ellipsoids aligned with the torso; pelvis with the hips.
    chest = 0.55 * p["shoulder_mid"] + 0.45 * p["waist"] + rt @ np.array([0, 0.02, 0.01]) * s
    builder.add(chest, rt, np.array([0.175, 0.20, 0.105]) * s, shirt, 0.08, owner)
    belly = 0.5 * p["waist"] + 0.5 * (p["left_hip"] + p["right_hip"]) / 2
    builder.add(belly, rt, np.array([0.16, 0.17, 0.115]) * s, shirt, 0.08, owner)
    builder.bone(p["left_hip"], p["right_hip"], 0.095 * s, trousers, 0.05, owner, extend=0.07 * s)
    builder.bone(p["shoulder_mid"], p["head_pivot"], 0.05 * s, skin, 0.1, owner, extend=0.02)
    # Head, hair and face features.
    builder.add(p["head_centre"], rh, np.array([0.078, 0.108, 0.092]) * s, skin, 0.2, owner)
    # Hair adds ~3 cm on top of the skull: docs/design.md's head_top (E + 1.5 (E - M)) then lies
    # inside the silhouette, as it does on a real head, instead of on its very edge.
    hair_centre = p["head_centre"] + rh @ np.array([0.0, -0.042, 0.016]) * s
    builder.add(hair_centre, rh, np.array([0.085, 0.095, 0.090]) * s, hair, 0.25, owner)
    forward = -rh[:, 2]  # the face looks along the head's -z
    for side in ("left", "right"):
        eye = p[f"{side}_eye"]
        builder.sphere(eye + forward * 0.004 * s, 0.013 * s, _WHITE, 0.5, owner)
        builder.sphere(eye + forward * 0.014 * s, 0.0065 * s, _DARK, 0.6, owner)
        brow = eye + rh @ np.array([0.0, -0.022, -0.004]) * s
        builder.add(brow, rh, np.array([0.018, 0.004, 0.006]) * s, hair, 0.05, owner)
        builder.add(p[f"{side}_ear"], rh, np.array([0.012, 0.026, 0.016]) * s, skin, 0.1, owner)
    builder.add(p["nose"] + forward * -0.006 * s, rh, np.array([0.011, 0.02, 0.014]) * s, skin,
                0.3, owner)
    mouth = 0.5 * (p["mouth_left"] + p["mouth_right"]) + forward * 0.003 * s
    opening = 0.004 + 0.013 * float(p["mouth"])
    builder.add(mouth, rh, np.array([0.024, opening, 0.008]) * s, _LIPS, 0.3, owner)
    # Arms: deltoid, upper arm (sleeve), elbow, forearm (sleeve), hand.
    for side in ("left", "right"):
        shoulder, elbow, wrist, hand = (p[f"{side}_{j}"] for j in ("shoulder", "elbow", "wrist",
                                                                    "hand"))
        builder.sphere(shoulder, 0.058 * s, shirt, 0.08, owner)
        builder.bone(shoulder, elbow, 0.048 * s, shirt, 0.08, owner)
        builder.sphere(elbow, 0.043 * s, shirt, 0.08, owner)
        builder.bone(elbow, wrist, 0.038 * s, shirt, 0.08, owner, extend=-0.01)
        builder.bone(wrist, hand + (hand - wrist) * 0.1, 0.033 * s, skin, 0.15, owner)
        builder.bone(p[f"{side}_hip"], p[f"{side}_knee"], 0.072 * s, trousers, 0.05, owner,
                     extend=0.03)
        builder.bone(p[f"{side}_knee"], p[f"{side}_ankle"], 0.052 * s, trousers, 0.05, owner,
                     extend=0.03)


def _studio(builder: _Builder, scene: SceneStyle) -> None:
    """Chairs behind each person and a low table between them (static scene objects)."""
    seated = [scene.person(role) for role in scene.roles]
    if scene.third is not None:
        seated.append(scene.third)
    for person in seated:
        c = np.asarray(person.position)
        yaw = person.yaw
        back = np.array([np.sin(yaw), 0.0, np.cos(yaw)])  # the person's +z (behind them)
        side = np.array([np.cos(yaw), 0.0, -np.sin(yaw)])
        up = np.array([0.0, -1.0, 0.0])
        axes = np.stack([side, up, back], 1)
        builder.add(c + back * 0.24 + up * 0.30, axes, (0.30, 0.36, 0.07), scene.chair, 0.1)
        builder.add(c + up * -0.12 + back * 0.0, axes, (0.30, 0.07, 0.30), scene.chair, 0.1)
        # Armrests out of the hands' way (a hand behind an armrest would hide its wrist).
        for sgn in (-1.0, 1.0):
            builder.add(c + side * sgn * 0.38 + up * -0.02 + back * 0.08, axes,
                        (0.045, 0.10, 0.22), scene.chair, 0.1)
    if len(scene.roles) < 2:
        return  # a remote guest's own room: one chair
    depth = 0.5 * (scene.host.position[2] + scene.guest.position[2])
    table = np.array([0.0, 0.14, depth - 0.25])
    builder.add(table, np.eye(3), (0.22, 0.03, 0.18), scene.accent, 0.4)
    builder.add(table + np.array([0, 0.18, 0]), np.eye(3), (0.04, 0.18, 0.04), scene.accent, 0.3)


class Renderer:
    """Renders frames of one episode's scene; reuse it for every frame of the episode."""

    def __init__(self, scene: SceneStyle) -> None:
        self.scene = scene
        cam = scene.camera
        self.height, self.width = cam.height, cam.width
        u = (np.arange(cam.width) + 0.5 - cam.width / 2.0) / cam.focal_px
        v = (np.arange(cam.height) + 0.5 - cam.height / 2.0) / cam.focal_px
        self.rays = np.stack(np.broadcast_arrays(u[None, :], v[:, None], 1.0), -1)  # (H, W, 3)
        self.view = -self.rays / np.linalg.norm(self.rays, axis=-1, keepdims=True)
        self.static_rgb, self.static_depth = self._static()

    def _backdrop(self) -> np.ndarray:
        cam = self.scene.camera
        zoom, shift, tone = self.scene.backdrop
        rows = 0.5 + (np.linspace(0.0, 1.0, cam.height)[:, None, None] - 0.5) / zoom
        cols = np.linspace(-1.0, 1.0, cam.width)[None, :, None] / zoom + shift
        wall = np.asarray(self.scene.wall) * tone
        image = wall * (1.15 - 0.45 * rows) * (1.0 - 0.25 * cols**2)
        stripes = (np.sin(cols * 9.0 + 0.7) > 0.93) * 0.12
        image = image + stripes * np.asarray(self.scene.accent)
        floor = rows > 0.78
        image = np.where(floor, np.asarray(self.scene.wall) * 0.45 + 0.05, image)
        return np.broadcast_to(image, (cam.height, cam.width, 3)).astype(np.float32)

    def _static(self) -> tuple[np.ndarray, np.ndarray]:
        builder = _Builder(self.scene.camera)
        _studio(builder, self.scene)
        background = self._backdrop()
        depth = np.full((self.height, self.width), np.inf, np.float32)
        rgb, depth, _ = self._trace(builder.build(), background, depth)
        return rgb, depth

    def _trace(self, prims: Ellipsoids, background: np.ndarray, depth: np.ndarray):
        """Ray-trace `prims` over a background colour and depth; returns rgb, depth, mask."""
        cam = self.scene.camera
        depth = depth.copy()
        index = np.full((self.height, self.width), -1, np.int32)
        normal = np.zeros((self.height, self.width, 3), np.float32)
        for i in range(len(prims.centres)):
            c, m, r = prims.centres[i], prims.to_unit[i], prims.radius[i]
            if c[2] - r <= 0.05:
                continue
            half = cam.focal_px * r / (c[2] - r) + 2.0
            u0 = cam.focal_px * c[0] / c[2] + cam.width / 2.0
            v0 = cam.focal_px * c[1] / c[2] + cam.height / 2.0
            x0, x1 = max(int(u0 - half), 0), min(int(u0 + half) + 1, cam.width)
            y0, y1 = max(int(v0 - half), 0), min(int(v0 + half) + 1, cam.height)
            if x0 >= x1 or y0 >= y1:
                continue
            d = self.rays[y0:y1, x0:x1]
            qd = d @ m.T
            qo = -(m @ c)
            a = np.einsum("hwk,hwk->hw", qd, qd)
            b = 2.0 * (qd @ qo)
            cc = qo @ qo - 1.0
            disc = b * b - 4.0 * a * cc
            hit = disc > 0.0
            if not hit.any():
                continue
            t = np.where(hit, (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a), np.inf)
            zone = depth[y0:y1, x0:x1]
            closer = hit & (t > 0.0) & (t < zone)
            if not closer.any():
                continue
            zone[closer] = t[closer]
            p = d[closer] * t[closer][:, None] - c
            n = p @ m.T @ m
            n /= np.linalg.norm(n, axis=-1, keepdims=True)
            normal[y0:y1, x0:x1][closer] = n
            index[y0:y1, x0:x1][closer] = i
        covered = index >= 0
        rgb = background.copy()
        mask = np.zeros((self.height, self.width), np.uint8)
        if covered.any():
            idx = index[covered]
            n = normal[covered]
            v = self.view[covered]
            albedo = prims.colour[idx]
            key = np.clip(n @ _LIGHT, 0.0, None)[:, None]
            fill = np.clip(n @ _FILL, 0.0, None)[:, None]
            half = _LIGHT + v
            half /= np.linalg.norm(half, axis=-1, keepdims=True)
            spec = (np.clip(np.einsum("pk,pk->p", n, half), 0.0, None) ** 24 *
                    prims.shine[idx])[:, None]
            rim = (1.0 - np.abs(np.einsum("pk,pk->p", n, v))) ** 3 * 0.35
            rgb[covered] = albedo * (0.28 + 0.62 * key + 0.22 * fill) + spec + rim[:, None]
            mask[covered] = prims.owner[idx]
        return rgb, depth, mask

    def render(self, points: dict[str, dict], k: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame k of per-role `body_points` -> (H, W, 3) uint8 RGB and (H, W) person mask.

        points: the people to draw (host, guest, third), each as `body_points` of the frames.
        """
        builder = _Builder(self.scene.camera)
        for role, person_points in points.items():
            person_ellipsoids(builder, self.scene.person(role), person_points, k)
        rgb, _, mask = self._trace(builder.build(), self.static_rgb, self.static_depth)
        return (np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8), mask


_RENDERERS: dict[str, Renderer] = {}
_MAX_RENDERERS = 8  # an episode has at most 5 cameras (two-shot, 2 close-ups, 2 panels)


def renderer_for(scene: SceneStyle) -> Renderer:
    """One Renderer per scene per process (worker processes render many chunks of an episode)."""
    key = repr(scene)
    renderer = _RENDERERS.get(key)
    if renderer is None:
        if len(_RENDERERS) >= _MAX_RENDERERS:
            _RENDERERS.clear()
        renderer = _RENDERERS[key] = Renderer(scene)
    return renderer


def render_frames(scene: SceneStyle, channels: np.ndarray, schedule: np.ndarray | None = None,
                  panels: tuple | None = None, third: np.ndarray | None = None,
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(n, 2, N_CHANNELS) channels (roles host, guest) -> (n, H, W, 3) RGB, (n, H, W) masks.

    schedule: (n,) the view of each frame and panels: per view its `cameras.Panel`s (None: every
    frame through `scene`'s own camera). third: (n, N_CHANNELS) the walk-on third person's
    channels, NaN rows where they are not in the studio (None: nobody).
    """
    width, height = scene.camera.width, scene.camera.height
    if schedule is None or panels is None:
        from tasks.sources.synth_show.cameras import Panel

        schedule, panels = np.zeros(len(channels), np.int8), ((Panel(scene, 0, 0),),)
    frames = np.empty((len(channels), height, width, 3), np.uint8)
    masks = np.empty((len(channels), height, width), np.uint8)
    present = np.zeros(len(channels), bool) if third is None else ~np.isnan(third).any(axis=1)
    for view in np.unique(schedule).tolist():
        ks = np.flatnonzero(schedule == view)
        for panel in panels[view]:
            renderer = renderer_for(panel.scene)
            points = {role: body_points(panel.scene.person(role), channels[ks, i])
                      for i, role in enumerate(ROLES) if role in panel.scene.roles}
            walk_on = None
            if third is not None and panel.scene.third is not None and present[ks].any():
                walk_on = body_points(panel.scene.third, np.nan_to_num(third[ks]))
            x0, x1 = panel.x0, panel.x0 + panel.scene.camera.width
            for j, k in enumerate(ks.tolist()):
                drawn = dict(points)
                if walk_on is not None and present[k]:
                    drawn["third"] = walk_on
                frames[k, :, x0:x1], masks[k, :, x0:x1] = renderer.render(drawn, j)
    return frames, masks
