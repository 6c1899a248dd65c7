"""The mannequin: appearance per episode, pose channels, forward kinematics and its primitives.

Frames
------
* Person-local (metres): origin at the hip midpoint, x to the person's LEFT, y DOWN, z BACKWARD
  (the person faces -z). For a person facing the camera this is MediaPipe's world frame
  (x image-right, y down, z away from the camera; tasks/gesture/keypoints.py).
* Camera: x image-right, y down, z forward (depth). The scene is built in world coordinates with
  the same axes and seen by a camera with a small pitch/yaw/roll; `project` uses a pinhole with
  rays (x/z, y/z, 1), so a ray parameter IS the depth.

Pose channels (radians unless noted), one row per frame and person: torso lean (pitch forward,
roll sideways, yaw twist about the hips), head (pitch = nod down, yaw, roll), per arm shoulder
flexion (forward raise), abduction (side raise), humeral twist (positive moves the hand toward
the midline) and elbow flexion, and `mouth` (0..1 opening from the audio level).

The same `body_points` call gives the ground truth and places the rendered primitives, so the
truth is the rendered body, not a separate model of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from storage_schemas.core.vocab import HOST, ROLES

CHANNELS = (
    "torso_pitch", "torso_roll", "torso_yaw",
    "head_pitch", "head_yaw", "head_roll",
    "left_flex", "left_abd", "left_twist", "left_elbow",
    "right_flex", "right_abd", "right_twist", "right_elbow",
    "mouth",
)
N_CHANNELS = len(CHANNELS)


def channel(name: str) -> int:
    """Column of a pose channel, by name (docs/architecture.md, rule 6)."""
    return CHANNELS.index(name)


def arm_channels(side: str) -> tuple[int, int, int, int]:
    """(flex, abd, twist, elbow) columns of one arm."""
    return tuple(channel(f"{side}_{part}") for part in ("flex", "abd", "twist", "elbow"))


# Seated rest pose: hands resting on the thighs, forearms forward.
REST = {
    "torso_pitch": 0.04, "left_flex": np.radians(18), "left_abd": np.radians(10),
    "left_twist": np.radians(25), "left_elbow": np.radians(70),
    "right_flex": np.radians(18), "right_abd": np.radians(10),
    "right_twist": np.radians(25), "right_elbow": np.radians(70),
}


def rest_pose() -> np.ndarray:
    """(N_CHANNELS,) the seated rest pose."""
    pose = np.zeros(N_CHANNELS)
    for name, value in REST.items():
        pose[channel(name)] = value
    return pose


@dataclass(frozen=True)
class PersonStyle:
    """One person's body and looks in one episode (metres, RGB in 0..1)."""

    role: str
    position: tuple[float, float, float]  # hip midpoint in world coordinates
    yaw: float  # radians about the vertical; negative turns the host toward image-right
    scale: float
    skin: tuple[float, float, float]
    shirt: tuple[float, float, float]
    trousers: tuple[float, float, float]
    hair: tuple[float, float, float]

    @property
    def partner_sign(self) -> float:
        """Sign of a head/torso yaw that turns this person toward the other one."""
        return -1.0 if self.role == HOST else 1.0


@dataclass(frozen=True)
class CameraStyle:
    """Pinhole camera: centre (world), pitch (down positive), yaw, roll, focal length, size."""

    centre: tuple[float, float, float]
    pitch: float
    yaw: float
    roll: float
    focal_px: float
    width: int
    height: int

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) world-from-camera rotation."""
        return _ry(self.yaw) @ _rx(-self.pitch) @ _rz(self.roll)


@dataclass(frozen=True)
class SceneStyle:
    """Everything that looks different from one episode to the next."""

    camera: CameraStyle
    host: PersonStyle
    guest: PersonStyle
    wall: tuple[float, float, float]
    accent: tuple[float, float, float]
    chair: tuple[float, float, float]
    # who of host and guest this camera's room holds (a split screen's panel: one of them)
    roles: tuple[str, ...] = ROLES
    # a walk-on third person in the studio (drawn in the frames the episode says), or None
    third: PersonStyle | None = None
    # the painted backdrop as this camera sees it: (zoom, horizontal shift in half-widths,
    # brightness); a close-up camera sees a magnified, darker part of the set
    backdrop: tuple[float, float, float] = (1.0, 0.0, 1.0)

    def person(self, role: str) -> PersonStyle:
        if role == "third":
            if self.third is None:
                raise ValueError("this scene has no third person")
            return self.third
        return self.host if role == HOST else self.guest


def draw_third_person(rng: np.random.Generator, scene: SceneStyle) -> PersonStyle:
    """A walk-on guest seated between and behind the two (as big as them: not background)."""
    depth = 0.5 * (scene.host.position[2] + scene.guest.position[2]) + rng.uniform(0.5, 0.7)
    pick = rng.permutation(len(SHIRTS))
    return PersonStyle(
        role="third", position=(rng.uniform(-0.05, 0.05), rng.uniform(-0.03, 0.03), depth),
        yaw=float(np.radians(rng.uniform(-5, 5))), scale=float(rng.uniform(0.95, 1.05)),
        skin=_colour(rng, SKIN_TONES[int(rng.integers(len(SKIN_TONES)))], 0.04),
        shirt=_colour(rng, SHIRTS[int(pick[0])], 0.06),
        trousers=_colour(rng, (0.18, 0.18, 0.22), 0.05),
        hair=_colour(rng, HAIR[int(rng.integers(len(HAIR)))], 0.04),
    )


def _colour(rng: np.random.Generator, base: tuple[float, float, float], spread: float):
    return tuple(float(np.clip(c + rng.uniform(-spread, spread), 0.02, 0.98)) for c in base)


SKIN_TONES = ((0.92, 0.74, 0.62), (0.80, 0.60, 0.45), (0.62, 0.43, 0.30), (0.45, 0.30, 0.21))
SHIRTS = ((0.15, 0.25, 0.55), (0.60, 0.15, 0.15), (0.20, 0.45, 0.30), (0.35, 0.35, 0.38),
          (0.75, 0.55, 0.20), (0.45, 0.25, 0.50))
HAIR = ((0.10, 0.07, 0.05), (0.35, 0.22, 0.12), (0.70, 0.55, 0.30), (0.45, 0.45, 0.45))


def draw_scene(rng: np.random.Generator, width: int, height: int, focal_px: float) -> SceneStyle:
    """Camera, people's places, sizes and colours for one episode."""
    depth = rng.uniform(2.8, 3.2)
    # Close enough to look at each other, far enough apart that spread arms stay in frame.
    spacing = rng.uniform(0.60, 0.70)
    people = []
    for role, side in (("host", -1.0), ("guest", 1.0)):
        pick = rng.permutation(len(SHIRTS))
        people.append(PersonStyle(
            role=role,
            position=(side * spacing + rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.03),
                      depth + rng.uniform(-0.1, 0.1)),
            yaw=-side * np.radians(rng.uniform(20, 30)),
            scale=float(rng.uniform(0.93, 1.07)),
            skin=_colour(rng, SKIN_TONES[int(rng.integers(len(SKIN_TONES)))], 0.04),
            shirt=_colour(rng, SHIRTS[int(pick[0])], 0.06),
            trousers=_colour(rng, (0.18, 0.18, 0.22), 0.05),
            hair=_colour(rng, HAIR[int(rng.integers(len(HAIR)))], 0.04),
        ))
    camera = CameraStyle(
        centre=(rng.uniform(-0.05, 0.05), -rng.uniform(0.50, 0.62), 0.0),
        pitch=np.radians(rng.uniform(3, 8)),
        yaw=np.radians(rng.uniform(-2.5, 2.5)),
        roll=np.radians(rng.uniform(-1.0, 1.0)),
        focal_px=float(focal_px * rng.uniform(0.96, 1.04)),
        width=width,
        height=height,
    )
    return SceneStyle(
        camera=camera, host=people[0], guest=people[1],
        wall=_colour(rng, (0.30, 0.36, 0.48), 0.08),
        accent=_colour(rng, (0.75, 0.60, 0.30), 0.10),
        chair=_colour(rng, (0.45, 0.20, 0.15), 0.08),
    )


# --- rotations (batched over leading axes) -------------------------------------------------

def _rx(a):
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1),
                     np.stack([z, s, c], -1)], -2)


def _ry(a):
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1),
                     np.stack([-s, z, c], -1)], -2)


def _rz(a):
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)


def _apply(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n,3,3) @ (n,3) or (3,) -> (n,3)."""
    return np.einsum("nij,nj->ni", r, np.broadcast_to(v, (r.shape[0], 3)))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# --- body dimensions (metres, before the person's scale) ----------------------------------
SPINE = 0.50  # hip midpoint -> shoulder midpoint
SHOULDER_HALF = 0.175
HIP_HALF = 0.10
NECK = 0.13  # shoulder midpoint -> head pivot
HEAD_CENTRE = np.array([0.0, -0.075, -0.01])  # from the head pivot, head frame
UPPER_ARM = 0.29
FOREARM = 0.255
THIGH = 0.44
SHIN = 0.46
# Face features in the head frame, relative to the head centre (the face looks along -z).
EYE = np.array([0.033, -0.012, -0.080])
MOUTH_CORNER = np.array([0.026, 0.048, -0.074])
NOSE = np.array([0.0, 0.018, -0.097])
EAR = np.array([0.079, 0.0, 0.0])


def _arm(shoulder, side_sign, flex, abd, twist, elbow, scale):
    """Elbow, wrist and hand-tip points of one arm in the torso frame, (n,3) each."""
    d_upper = _unit(np.stack([side_sign * np.sin(abd), np.cos(abd) * np.cos(flex),
                              -np.cos(abd) * np.sin(flex)], -1))
    forward = np.array([0.0, 0.0, -1.0])
    b0 = forward - (d_upper @ forward)[:, None] * d_upper
    # An arm pointing straight forward has no forward bend: bend upward instead.
    degenerate = np.linalg.norm(b0, axis=-1) < 1e-3
    b0[degenerate] = np.array([0.0, -1.0, 0.0])
    b0 = _unit(b0)
    medial = side_sign * np.cross(d_upper, b0)
    bend = np.cos(twist)[:, None] * b0 + np.sin(twist)[:, None] * medial
    d_fore = np.cos(elbow)[:, None] * d_upper + np.sin(elbow)[:, None] * bend
    elbow_p = shoulder + UPPER_ARM * scale * d_upper
    wrist_p = elbow_p + FOREARM * scale * d_fore
    hand_p = wrist_p + 0.085 * scale * d_fore
    return elbow_p, wrist_p, hand_p, d_upper, d_fore


def body_points(person: PersonStyle, channels: np.ndarray) -> dict[str, np.ndarray]:
    """(n, N_CHANNELS) -> named points (n, 3) in world coordinates, plus head/torso rotations.

    Names follow MediaPipe's landmarks where one exists (left_eye, mouth_left, left_shoulder,
    ...), so the ground truth goes through the same 33 -> 12 conversion as the estimate.
    """
    ch = np.atleast_2d(channels)
    n = ch.shape[0]
    s = person.scale
    c = {name: ch[:, i] for i, name in enumerate(CHANNELS)}
    r_torso = _ry(c["torso_yaw"]) @ _rx(c["torso_pitch"]) @ _rz(c["torso_roll"])
    r_head = r_torso @ _ry(c["head_yaw"]) @ _rx(c["head_pitch"]) @ _rz(c["head_roll"])
    local: dict[str, np.ndarray] = {}
    shoulder_mid = np.array([0.0, -SPINE * s, 0.0])
    for side, sign in (("left", 1.0), ("right", -1.0)):
        shoulder = shoulder_mid + np.array([sign * SHOULDER_HALF * s, 0.0, 0.01 * s])
        flex, abd, twist, elbow = (ch[:, i] for i in arm_channels(side))
        e, w, h, du, df = _arm(np.broadcast_to(shoulder, (n, 3)), sign, flex, abd, twist, elbow, s)
        local[f"{side}_shoulder"] = _apply(r_torso, shoulder)
        local[f"{side}_elbow"] = np.einsum("nij,nj->ni", r_torso, e)
        local[f"{side}_wrist"] = np.einsum("nij,nj->ni", r_torso, w)
        local[f"{side}_hand"] = np.einsum("nij,nj->ni", r_torso, h)
        local[f"{side}_upper_dir"] = np.einsum("nij,nj->ni", r_torso, du)
        local[f"{side}_fore_dir"] = np.einsum("nij,nj->ni", r_torso, df)
        hip = np.array([sign * HIP_HALF * s, 0.0, 0.0])
        knee = hip + np.array([0.02 * sign, -0.02, -THIGH * s])
        local[f"{side}_hip"] = np.broadcast_to(hip, (n, 3)).copy()
        local[f"{side}_knee"] = np.broadcast_to(knee, (n, 3)).copy()
        local[f"{side}_ankle"] = np.broadcast_to(knee + np.array([0.0, SHIN * s, 0.06]),
                                                 (n, 3)).copy()
    local["shoulder_mid"] = _apply(r_torso, shoulder_mid)
    local["waist"] = _apply(r_torso, np.array([0.0, -0.22 * s, 0.0]))
    pivot = _apply(r_torso, shoulder_mid + np.array([0.0, -NECK * s, 0.0]))
    local["head_pivot"] = pivot
    centre = pivot + _apply(r_head, HEAD_CENTRE * s)
    local["head_centre"] = centre
    for side, sign in (("left", 1.0), ("right", -1.0)):
        flip = np.array([sign, 1.0, 1.0])
        local[f"{side}_eye"] = centre + _apply(r_head, EYE * flip * s)
        local[f"mouth_{side}"] = centre + _apply(r_head, MOUTH_CORNER * flip * s)
        local[f"{side}_ear"] = centre + _apply(r_head, EAR * flip * s)
    local["nose"] = centre + _apply(r_head, NOSE * s)
    to_world = _ry(person.yaw)
    offset = np.asarray(person.position)
    world = {k: v @ to_world.T + (0.0 if k.endswith("_dir") else offset)
             for k, v in local.items()}
    world["mouth"] = c["mouth"].copy()
    world["r_head"] = np.einsum("ij,njk->nik", to_world, r_head)
    world["r_torso"] = np.einsum("ij,njk->nik", to_world, r_torso)
    return world


def to_camera(camera: CameraStyle, points: np.ndarray) -> np.ndarray:
    """World points (..., 3) -> camera coordinates (x right, y down, z depth)."""
    return (np.asarray(points) - np.asarray(camera.centre)) @ camera.rotation


def project(camera: CameraStyle, points_cam: np.ndarray) -> np.ndarray:
    """Camera points (..., 3) -> pixel coordinates (..., 2) (pinhole, principal point centred)."""
    p = np.asarray(points_cam)
    u = camera.focal_px * p[..., 0] / p[..., 2] + camera.width / 2.0
    v = camera.focal_px * p[..., 1] / p[..., 2] + camera.height / 2.0
    return np.stack([u, v], -1)
