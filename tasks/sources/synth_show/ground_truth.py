"""An episode's ground truth, computed without rendering: speech, turns, words, gestures, joints.

`generate_truth(config, index)` is the fast path (no video): it speaks the script, lays the
turns on the time line, runs the gesture grammar and computes both people's joints per frame.
The rendered path (`episode.py`) draws exactly these channels, so its truth is this truth.

Joint representation (identical to what the real pose path produces from MediaPipe):
* ``landmarks_world`` (frames, 2 people, 33, 3): MediaPipe's world convention, metres, origin at
  the hip midpoint, camera-aligned axes (x image-right, y down, z away from the camera).
  Landmarks the mannequin has (eyes, mouth corners, ears, nose, shoulders, elbows, wrists, hips,
  knees, ankles) are its own points; hand landmarks sit at the hand, feet at the ankle.
* ``keypoints_3d`` (frames, 2, 12, 3): `tasks.gesture.keypoints.landmarks_to_keypoints` of
  those, in the
  paper's frame (`mediapipe_world_to_paper`: (x, z, -y), z up). head_top/neck/chest/belly thus
  follow docs/design.md's formulas from the mannequin's own eye/mouth/shoulder/hip points.
* ``keypoints_2d`` (frames, 2, 12, 2): the same conversion on the landmarks' projections, in
  normalised image coordinates (x / width, y / height).
* Shoulders and elbows are the kinematic joint centres. MediaPipe marks the shoulder/elbow
  surface ~5-15 px above the centre (docs/design.md); the pose-model test reports errors raw and
  after
  removing that constant offset.
Role axis order is `ROLES` = (host, guest); host sits on the image's left. A second guest
(`guests = 2`) has turns and words of its own (speaker `guest2`) and its body in
``third_channels`` (the third seat).
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.vocab import GUEST, GUESTS, HOST, ROLES
from tasks.audio.speech import (
    Utterance,
    fresh_process_context,
    speaker,
    trim_silence,
)
from tasks.core.processes import owned_pool
from tasks.gesture.keypoints import (
    MEDIAPIPE_LANDMARKS,
    landmarks_to_keypoints,
    mediapipe_world_to_paper,
)
from tasks.sources.synth_show import dialogue, grammar
from tasks.sources.synth_show.body import (
    N_CHANNELS,
    SceneStyle,
    body_points,
    channel,
    draw_scene,
    draw_third_person,
    project,
    rest_pose,
    to_camera,
)
from tasks.sources.synth_show.cameras import VIEW_NAMES, Views, draw_views
from tasks.sources.synth_show.config import (
    STREAM_CAMERA,
    STREAM_DIALOGUE,
    STREAM_GESTURE,
    STREAM_SOUND,
    STREAM_STYLE,
    STREAM_VOICE,
    SynthShowConfig,
)
from tasks.sources.synth_show.sounds import EpisodeSound, Sound

TRACK_IDS = {HOST: 0, GUEST: 1}
SECOND_GUEST = GUESTS[1]  # `guests = 2`: speaks from the third seat (third_channels)
SENTENCE_GAP_S = (0.15, 0.45)  # pause between sentences of one turn (listener nods react)
TURN_GAP_S = (0.25, 0.9)  # silence between turns
LEAD_S = (0.3, 0.6)  # silence before the first turn
TAIL_S = 0.3  # silence kept after the last turn

# Which of the mannequin's points stands in for each MediaPipe landmark.
_LANDMARK_SOURCE = {
    "nose": "nose", "left_eye_inner": "left_eye", "left_eye": "left_eye",
    "left_eye_outer": "left_eye", "right_eye_inner": "right_eye", "right_eye": "right_eye",
    "right_eye_outer": "right_eye", "left_ear": "left_ear", "right_ear": "right_ear",
    "mouth_left": "mouth_left", "mouth_right": "mouth_right",
    **{f"{side}_{part}": f"{side}_{part}" for side in ("left", "right")
       for part in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")},
    **{f"{side}_{part}": f"{side}_hand" for side in ("left", "right")
       for part in ("pinky", "index", "thumb")},
    **{f"{side}_{part}": f"{side}_ankle" for side in ("left", "right")
       for part in ("heel", "foot_index")},
}


@dataclass(frozen=True)
class EpisodeTruth:
    """Everything known about one episode (arrays per frame; role axis = ROLES)."""

    show: str
    video_id: str
    index: int
    config_hash: str
    fps: float
    n_frames: int
    sample_rate: int
    turns: tuple[grammar.Turn, ...]
    words: tuple[grammar.Word, ...]
    events: tuple[grammar.GestureEvent, ...]
    personas: dict[str, grammar.Persona]
    scene: SceneStyle
    voices: dict[str, dict[str, object]]
    sounds: tuple[Sound, ...]  # broadcast sounds in the audio (none unless configured)
    channels: np.ndarray  # (frames, 2, N_CHANNELS) float64 pose channels (render input)
    landmarks_world: np.ndarray  # (frames, 2, 33, 3) float32
    landmarks_image: np.ndarray  # (frames, 2, 33, 2) float32, normalised
    keypoints_3d: np.ndarray  # (frames, 2, 12, 3) float32, paper frame
    keypoints_2d: np.ndarray  # (frames, 2, 12, 2) float32, normalised
    visibility: np.ndarray  # (frames, 2, 12) float32
    audio: np.ndarray  # (samples,) float32 mono, the whole episode
    enrollment: np.ndarray  # (samples,) float32: the host saying other text
    views: Views | None = None  # how each frame is filmed (cameras.py); None: the two-shot
    view: np.ndarray | None = None  # (frames,) int8 view code per frame (cameras.VIEW_NAMES)
    # The third seat: the walk-on guest (`third_person`) or the second guest (`guests = 2`).
    third_channels: np.ndarray | None = None  # (frames, N_CHANNELS), NaN where absent
    third_present: np.ndarray | None = None  # (frames,) bool: the third seat's person in shot

    @property
    def duration_s(self) -> float:
        return self.n_frames / self.fps

    def frame_times(self) -> np.ndarray:
        return np.arange(self.n_frames) / self.fps


def _voices(rng: np.random.Generator, config: SynthShowConfig) -> dict[str, dict[str, object]]:
    # Rates chosen so speech averages ~0.4 s per word, the paper's measured rate (V) that
    # makes one 10-frame step ~ one word; at 150-185 wpm it was 0.29 s and the 7-word cap
    # dropped words in half of all windows.
    voices: dict[str, dict[str, object]] = {
        HOST: {"voice": config.host_voice, "rate_wpm": int(rng.integers(105, 126)),
                 "pitch": int(rng.integers(38, 56))},
        GUEST: {"voice": config.guest_voice, "rate_wpm": int(rng.integers(110, 136)),
                  "pitch": int(rng.integers(48, 66))},
    }
    if config.guests == 2:  # drawn after the others: host and guest keep their voices
        voices[SECOND_GUEST] = {"voice": config.guest2_voice,
                                "rate_wpm": int(rng.integers(110, 136)),
                                "pitch": int(rng.integers(30, 46))}
    return voices


def _normalise(token: str) -> str:
    return "".join(ch for ch in token.lower() if ch.isalnum())


def _assemble(config: SynthShowConfig, plans: list[dialogue.TurnPlan],
              speak: Callable[[str, str], Utterance], n_frames: int, rng: np.random.Generator,
              sound: EpisodeSound | None = None):
    """Lay turns on the time line, speaking sentences as needed. Returns turns, words, tracks.

    speak(text, role) -> the role's utterance of text, trimmed to its words. `sound` (the
    broadcast-sound options) may lengthen a pause for an audience reaction or make the next
    speaker start early (cross-talk).
    """
    duration = n_frames / config.fps
    tracks: dict[str, np.ndarray] = {}
    turns: list[grammar.Turn] = []
    words: list[grammar.Word] = []
    t = float(rng.uniform(*LEAD_S))
    sentence_index = 0
    sr = 0
    for plan in plans:
        target = float(rng.uniform(config.turn_min_s, config.turn_max_s))
        gaps = rng.uniform(*SENTENCE_GAP_S, size=len(plan.sentences))
        # The last turn is cut to what still fits before the episode's tail; the first turn
        # leaves at least half of the episode so that even a short one holds a reply.
        room = duration - TAIL_S - t
        limit = min(config.turn_max_s, room / 2 if not turns else room)
        chosen: list[tuple[str, Utterance]] = []
        length = 0.0
        for j, text in enumerate(plan.sentences):
            utt = speak(text, plan.speaker)
            extra = utt.duration_s + (gaps[j] if chosen else 0.0)
            if length + extra > limit:
                continue
            chosen.append((text, utt))
            length += extra
            if length >= target:
                break
        if length < config.turn_min_s:
            break
        for n_in_turn, (text, utt) in enumerate(chosen):
            if n_in_turn:
                t += float(gaps[n_in_turn])
            sr = utt.sample_rate
            for role in (*ROLES, plan.speaker):
                tracks.setdefault(role, np.zeros(int(np.ceil(duration * sr)) + 1, np.float32))
            first = int(round(t * sr))
            tracks[plan.speaker][first:first + len(utt.samples)] += utt.samples
            for w_i, w in enumerate(utt.words):
                # Millisecond times: what WebVTT can carry, so words parsed back from the
                # captions equal these exactly.
                words.append(grammar.Word(
                    text=_normalise(w.text), raw=w.text, start_s=round(t + w.start_s, 3),
                    end_s=round(t + w.end_s, 3),
                    speaker=plan.speaker, turn_index=len(turns), sentence_index=sentence_index,
                    sentence_end=w_i == len(utt.words) - 1, question=text.endswith("?"),
                ))
            sentence_index += 1
            t += utt.duration_s
        spoken = [w for w in words if w.turn_index == len(turns)]
        turns.append(grammar.Turn(len(turns), plan.speaker, spoken[0].start_s, spoken[-1].end_s))
        gap = float(rng.uniform(*TURN_GAP_S))
        if sound is not None:
            gap = sound.gap_after(t, t - turns[-1].start_s, gap)
        t += gap
    if len(turns) < 2:
        raise InputError(
            f"episode of {duration:.1f} s holds fewer than two turns: raise min_duration_s"
        )
    return turns, words, {role: track[: int(round(duration * sr))] for role, track in
                          tracks.items()}


def _mouth(track: np.ndarray, sr: int, n_frames: int, fps: float) -> np.ndarray:
    """Mouth opening per frame from the RMS of the person's own audio (0..1)."""
    hop = sr / fps
    out = np.zeros(n_frames)
    for f in range(n_frames):
        chunk = track[int(f * hop): int((f + 1) * hop)]
        if chunk.size:
            out[f] = np.sqrt(np.mean(chunk.astype(np.float64) ** 2))
    return np.clip(out / 0.12, 0.0, 1.0)


def _landmarks(scene: SceneStyle, role: str, channels: np.ndarray):
    """(frames, 33, 3) world landmarks (MediaPipe convention), (frames, 33, 2) normalised image."""
    points = body_points(scene.person(role), channels)
    cam = scene.camera
    names = [_LANDMARK_SOURCE[name] for name in MEDIAPIPE_LANDMARKS]
    world = np.stack([points[n] for n in names], axis=1)  # (frames, 33, 3)
    in_camera = to_camera(cam, world)
    hips = 0.5 * (in_camera[:, MEDIAPIPE_LANDMARKS.index("left_hip")]
                  + in_camera[:, MEDIAPIPE_LANDMARKS.index("right_hip")])
    image = project(cam, in_camera) / np.array([cam.width, cam.height])
    return in_camera - hips[:, None, :], image


def _filmed_landmarks(views: Views, role: str, channels: np.ndarray):
    """`_landmarks` of one role through each frame's view: world (frames, 33, 3), image
    (frames, 33, 2) in full-frame fractions, and whether each landmark is inside its panel."""
    n = len(channels)
    world = np.zeros((n, len(MEDIAPIPE_LANDMARKS), 3))
    image = np.zeros((n, len(MEDIAPIPE_LANDMARKS), 2))
    inside = np.zeros((n, len(MEDIAPIPE_LANDMARKS)))
    for view in np.unique(views.schedule).tolist():
        ks = np.flatnonzero(views.schedule == view)
        panel = views.panel_of(view, role)
        w, i = _landmarks(panel.scene, role, channels[ks])
        shown = role in panel.scene.roles
        inside[ks] = np.all((i >= 0.0) & (i <= 1.0), axis=-1) & shown
        i = i.copy()
        i[..., 0] = (i[..., 0] * panel.scene.camera.width + panel.x0) / views.width
        world[ks], image[ks] = w, i
    return world, image, inside


def _speaker_at(turns: list[grammar.Turn], n_frames: int, fps: float) -> np.ndarray:
    """(frames,) 0 the host speaks, 1 the guest, -1 nobody (or a second guest)."""
    out = np.full(n_frames, -1, np.int64)
    for turn in turns:
        if turn.speaker not in ROLES:
            continue
        out[int(turn.start_s * fps):int(np.ceil(turn.end_s * fps))] = ROLES.index(turn.speaker)
    return out


def _third_person(turns: list[grammar.Turn], n_frames: int, fps: float,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The walk-on guest: (frames,) present from the gap before a turn of the episode's second
    half on; (frames, N_CHANNELS) seated idle motion (NaN before they arrive)."""
    later = [t for t in turns[1:] if t.start_s * fps >= n_frames / 2] or list(turns[-1:])
    arrival = later[int(rng.integers(len(later)))]
    index = turns.index(arrival)
    gap_start = turns[index - 1].end_s if index else 0.0
    first = int(round(0.5 * (gap_start + arrival.start_s) * fps))
    present = np.arange(n_frames) >= first
    motion = _seated_motion(n_frames, fps, rng)
    motion[~present] = np.nan
    return present, motion


def _seated_motion(n_frames: int, fps: float, rng: np.random.Generator) -> np.ndarray:
    """(frames, N_CHANNELS) the third seat's idle motion: slow head turns, sway, one arm."""
    t = np.arange(n_frames) / fps
    phase = rng.uniform(0, 2 * np.pi, 4)
    motion = np.tile(rest_pose(), (n_frames, 1))
    motion[:, channel("head_yaw")] += 0.15 * np.sin(0.7 * t + phase[0])
    motion[:, channel("head_pitch")] += 0.05 * np.sin(1.1 * t + phase[1])
    motion[:, channel("torso_roll")] += 0.03 * np.sin(0.5 * t + phase[2])
    motion[:, channel("right_elbow")] += 0.25 * np.sin(0.9 * t + phase[3])
    assert motion.shape[1] == N_CHANNELS
    return motion


def _second_guest(n_frames: int, fps: float, mouth: np.ndarray,
                  rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The second guest in the third seat: (frames,) present from the first frame; (frames,
    N_CHANNELS) seated idle motion with the mouth moving with the second guest's voice."""
    motion = _seated_motion(n_frames, fps, rng)
    motion[:, channel("mouth")] = mouth
    return np.ones(n_frames, bool), motion


def _grammar_inputs(turns: list[grammar.Turn], words: list[grammar.Word]
                    ) -> tuple[list[grammar.Turn], list[grammar.Word], list[int]]:
    """The host's and the first guest's turns and words (the gesture grammar animates the two
    of them; a second guest's turns are pauses to it), and each kept word's index in `words`."""
    keep = [i for i, w in enumerate(words) if w.speaker in ROLES]
    return [t for t in turns if t.speaker in ROLES], [words[i] for i in keep], keep


def generate_truth(config: SynthShowConfig, index: int) -> EpisodeTruth:
    """The ground truth of episode `index` of `config`'s show, without rendering.

    Runs in a fresh process: espeak-ng carries state from one utterance to the next (measured:
    the same sentence spoken twice in one process differs by ~10 ms and in its samples, even
    after espeak_Terminate; a fixed espeak_ng_SetRandSeed only removes the noise part), while
    the same sequence of calls in a fresh process is identical run after run. The same seed
    must give the same episode, so every episode speaks its script in a process of its own.
    """
    with owned_pool(1, fresh_process_context()) as pool:
        return pool.submit(build_truth, config, index).result()


def build_truth(config: SynthShowConfig, index: int) -> EpisodeTruth:
    """`generate_truth` in this process: reproducible only as a process's first episode."""
    rng_dialogue = config.rng(index, STREAM_DIALOGUE)
    rng_style = config.rng(index, STREAM_STYLE)
    rng_gesture = config.rng(index, STREAM_GESTURE)
    voices = _voices(config.rng(index, STREAM_VOICE), config)
    duration = float(rng_dialogue.uniform(config.min_duration_s, config.max_duration_s))
    n_frames = int(round(duration * config.fps))
    n_plans = int(np.ceil(n_frames / config.fps / 2.0)) + 2  # turns are >= 1 s plus gaps
    plans = dialogue.plan_turns(n_plans, rng_dialogue, guests=config.guests)
    engine = speaker()

    def speak(text: str, role: str) -> Utterance:
        v = voices[role]
        # Each sentence's audio runs from its first word's onset to its last word's end.
        return trim_silence(engine.say(text, str(v["voice"]), int(v["rate_wpm"]),
                                       int(v["pitch"])))

    sound = EpisodeSound(config, config.rng(index, STREAM_SOUND)) if config.broadcast_sound \
        else None
    turns, words, tracks = _assemble(config, plans, speak, n_frames, rng_dialogue, sound)
    host = voices["host"]
    enrollment = engine.say(dialogue.ENROLLMENT_TEXT, str(host["voice"]), int(host["rate_wpm"]),
                            int(host["pitch"]))
    sr = enrollment.sample_rate
    speech = tracks[HOST] + tracks[GUEST]
    for role in tracks.keys() - set(ROLES):  # a second guest
        speech = speech + tracks[role]
    audio, sounds = speech.clip(-1.0, 1.0).astype(np.float32), ()
    if sound is not None:
        audio, sounds = sound.mix(
            speech, [(t.start_s, t.end_s) for t in turns], sr,
            lambda text, voice, rate, pitch: engine.say(text, voice, rate, pitch).samples)

    scene = draw_scene(rng_style, config.width, config.height, config.focal_px)
    personas = grammar.draw_personas(rng_gesture)
    pair_turns, pair_words, word_index = _grammar_inputs(turns, words)
    events = grammar.plan_events(pair_turns, pair_words, personas, rng_gesture)
    if len(pair_words) < len(words):  # events name their trigger word's index in `words`
        events = [replace(e, word_index=word_index[e.word_index]) if e.word_index >= 0 else e
                  for e in events]
    mouth = {role: _mouth(tracks[role], sr, n_frames, config.fps) for role in ROLES}
    signs = {role: scene.person(role).partner_sign for role in ROLES}
    channels = grammar.animate(events, pair_turns, pair_words, personas, signs, mouth,
                               n_frames, config.fps, rng_gesture)

    rng_camera = config.rng(index, STREAM_CAMERA)
    third_present = third_channels = None
    if config.third_person:
        scene = replace(scene, third=draw_third_person(rng_camera, scene))
        third_present, third_channels = _third_person(turns, n_frames, config.fps, rng_camera)
    elif config.guests == 2:
        scene = replace(scene, third=draw_third_person(rng_camera, scene))
        third_present, third_channels = _second_guest(
            n_frames, config.fps,
            _mouth(tracks.get(SECOND_GUEST, np.zeros(1, np.float32)), sr, n_frames, config.fps),
            rng_camera)
    views = draw_views(scene, n_frames, _speaker_at(turns, n_frames, config.fps),
                       config.camera_cuts, config.split_screen, rng_camera)
    world, image, seen = zip(*(_filmed_landmarks(views, role, channels[role])
                               for role in ROLES), strict=True)
    world_lm = np.stack(world, axis=1)  # (frames, 2, 33, 3)
    image_lm = np.stack(image, axis=1)  # (frames, 2, 33, 2)
    inside = np.stack(seen, axis=1).astype(np.float64)
    kp3, vis = landmarks_to_keypoints(world_lm, inside)
    kp2, _ = landmarks_to_keypoints(image_lm, inside)
    return EpisodeTruth(
        show=config.show, video_id=config.video_id(index), index=index,
        config_hash=config.episode_hash(index), fps=config.fps, n_frames=n_frames,
        sample_rate=sr, turns=tuple(turns), words=tuple(words), events=tuple(events),
        personas=personas, scene=scene, voices=voices, sounds=tuple(sounds),
        channels=np.stack([channels[r] for r in ROLES], axis=1),
        landmarks_world=world_lm.astype(np.float32),
        landmarks_image=image_lm.astype(np.float32),
        keypoints_3d=mediapipe_world_to_paper(kp3).astype(np.float32),
        keypoints_2d=kp2.astype(np.float32),
        visibility=vis.astype(np.float32),
        audio=audio,
        enrollment=enrollment.samples,
        views=views, view=views.schedule.copy(), third_channels=third_channels,
        third_present=third_present if third_present is not None else np.zeros(n_frames, bool),
    )


def generate_truths(config: SynthShowConfig, indices: Iterable[int] | None = None,
                    workers: int = 2) -> Iterator[EpisodeTruth]:
    """Truth of many episodes (default: all of the show), in order, `workers` at a time.

    Each episode runs in a fresh process of its own (max_tasks_per_child=1; see
    `generate_truth` for why).
    """
    todo = list(range(config.n_episodes) if indices is None else indices)
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    with owned_pool(workers, fresh_process_context(), max_tasks_per_child=1) as pool:
        # A window of 2 episodes per worker in flight: hundreds of episodes never pile up in
        # memory (each holds its audio) while the caller writes them out.
        pending: deque[Future[EpisodeTruth]] = deque()
        for i in todo:
            pending.append(pool.submit(build_truth, config, i))
            if len(pending) >= 2 * workers:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()


# --- files --------------------------------------------------------------------------------

TRUTH_JSON = "truth.json"
TRUTH_ARRAYS = "truth_arrays.npz"
_ARRAYS = ("channels", "landmarks_world", "landmarks_image", "keypoints_3d", "keypoints_2d",
           "visibility", "view", "third_present")


def truth_document(truth: EpisodeTruth) -> dict[str, object]:
    """The JSON part of the ground truth: meta, turns, words, events, personas, scene."""
    return {
        "show": truth.show, "video_id": truth.video_id, "index": truth.index,
        "config_hash": truth.config_hash, "fps": truth.fps, "n_frames": truth.n_frames,
        "duration_s": truth.duration_s, "sample_rate": truth.sample_rate,
        "roles": list(ROLES), "track_ids": TRACK_IDS,
        "landmarks": list(MEDIAPIPE_LANDMARKS),
        "turns": [asdict(t) for t in truth.turns],
        "words": [asdict(w) for w in truth.words],
        "events": [asdict(e) for e in truth.events],
        "personas": {r: asdict(p) for r, p in truth.personas.items()},
        "scene": asdict(truth.scene),
        "voices": truth.voices,
        "sounds": [asdict(sound) for sound in truth.sounds],
        "arrays": {name: list(getattr(truth, name).shape) for name in _ARRAYS},
        "views": list(VIEW_NAMES),
        "cuts": [] if truth.views is None else truth.views.cuts().tolist(),
    }


def write_truth(truth: EpisodeTruth, folder: Path) -> tuple[Path, Path]:
    """Write truth.json and truth_arrays.npz, byte-identical for identical truth."""
    folder.mkdir(parents=True, exist_ok=True)
    doc_path, arrays_path = folder / TRUTH_JSON, folder / TRUTH_ARRAYS
    text = json.dumps(truth_document(truth), sort_keys=True, indent=1, default=float)
    _atomic_write(doc_path, text.encode())
    buffer = io.BytesIO()
    # np.savez stamps the current time into the zip; fixed timestamps make the file a pure
    # function of the arrays (the same seed gives the same bytes).
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name in _ARRAYS:
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            payload = io.BytesIO()
            np.lib.format.write_array(payload, np.ascontiguousarray(getattr(truth, name)),
                                      allow_pickle=False)
            archive.writestr(info, payload.getvalue())
    _atomic_write(arrays_path, buffer.getvalue())
    return doc_path, arrays_path


def _atomic_write(path: Path, payload: bytes) -> None:
    temp = path.with_name(f".tmp-{path.name}")
    temp.write_bytes(payload)
    temp.replace(path)


@dataclass(frozen=True)
class LoadedTruth:
    """Ground truth read back from an episode folder (what the tables need)."""

    document: dict
    arrays: dict[str, np.ndarray]

    @property
    def show(self) -> str:
        return str(self.document["show"])

    @property
    def video_id(self) -> str:
        return str(self.document["video_id"])


def read_truth(folder: Path) -> LoadedTruth:
    """Read an episode's truth.json + truth_arrays.npz."""
    doc_path, arrays_path = Path(folder) / TRUTH_JSON, Path(folder) / TRUTH_ARRAYS
    if not doc_path.exists() or not arrays_path.exists():
        raise InputError(f"no ground truth in {folder}: generate the episode first "
                         "(generate_episode / generate_show)")
    document = json.loads(doc_path.read_text())
    with np.load(arrays_path, allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files}
    return LoadedTruth(document, arrays)


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()

