"""SynthShowConfig: what one generated show is, validated at construction (docs/architecture.md,
rule 4)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass

import numpy as np

from storage_schemas.core.errors import ConfigError, InvalidIdError
from storage_schemas.core.skeleton import FPS
from storage_schemas.layout import validate_id, validate_show_name

# The generator's code (every module the episode renderer imports, tasks/core/caching.py's code
# hash): a change to it regenerates every cached episode (its stored hash no longer matches).
GENERATOR_MODULE = "tasks.sources.synth_show.episode"

# Random streams: one per concern, so that e.g. a change to the dialogue grammar does not move
# the camera of every episode.
STREAM_DIALOGUE = 1
STREAM_STYLE = 2
STREAM_GESTURE = 3
STREAM_VOICE = 4
STREAM_CAMERA = 5

STREAM_SOUND = 6  # the broadcast sound (sounds.py): murmur, music bed, reactions, cross-talk

# The broadcast-sound options and their "off" values.
SOUND_OFF = {"audience_snr_db": None, "music_snr_db": None, "reactions_per_min": 0.0,
             "cross_talk": 0.0}


@dataclass(frozen=True)
class SynthShowConfig:
    """A generated talk show: `n_episodes` episodes drawn from `seed`.

    show: show name (a path-safe id; becomes the `show` partition of every table).
    n_episodes: how many episodes `generate_show` makes (episode i depends only on
        (config minus n_episodes, i), so growing a show keeps existing episodes cached).
    seed: master seed; episode i draws from SeedSequence([seed, i, stream]).
    min_duration_s / max_duration_s: each episode's length is drawn uniformly from this range
        (20-120 s, the length of a talk-show segment, by default; short episodes of >= 5 s are
        allowed for tests).
    width / height / fps: the video format (the study in docs/design.md measured MediaPipe at
        640x360, 25 fps; the paper's models assume 25 fps).
    focal_px: the camera's focal length at this resolution (~600 px: a 55 degree field).
    host_voice / guest_voice: espeak-ng voices (docs/design.md: these two worked through ctypes).
    turn_min_s / turn_max_s: spoken length of one turn (issue: 1-8 s).
    audience_snr_db: an audience murmuring under the whole episode (a crowd of other espeak-ng
        voices), this many dB below the speech; None: a silent studio.
    music_snr_db: a band's music bed under the whole episode, this many dB below the speech;
        None: no bed.
    reactions_per_min: audience laughter, applause and band stings (1-4 s, -6..+3 dB of the
        speech) after turns, per minute on average; the next turn waits for them. 0: none.
    cross_talk: the share of changes of speaker where the next speaker starts 0.3-0.6 s
        before the other stops (both heard at once). 0: never.
    The four sound options are the audio mix only (the truth's `sounds` lists every sound);
    off, an episode keeps the key it had before they existed.
    crf: H.264 quality (lower = better; 20 keeps MediaPipe's accuracy on the mannequin).
    camera_cuts: the studio camera cuts between the two-shot and close-ups of the speaker
        (shots of 2-6 s; cameras.py); the truth has each frame's view and the cuts.
    split_screen: every frame is a remote interview: the host's camera in the left half, the
        guest's in the right half (each in a room of their own).
    third_person: a walk-on guest, as big as the two, takes a seat between and behind them at
        the start of a turn in the episode's second half and stays (truth: third_present).
    guests: 1 or 2. With 2, a second guest (`guest2`, voice `guest2_voice`) sits in the third
        seat, between and behind the two, from the first frame, and takes turns: after the
        host, and now and then straight after the first guest. Its turns are in the truth
        (`turns`, `words`, speaker `guest2`), its body in `third_channels` (idle motion, the
        mouth moving with its own voice). Set the show's `[show] guests = 2` as well, so the
        speaker stage tells the two guests apart.
    guest2_voice: the second guest's espeak-ng voice.
    """

    show: str = "synth"  # infra/shows/synth.toml names the demo show "synth"
    n_episodes: int = 3
    seed: int = 0
    min_duration_s: float = 20.0
    max_duration_s: float = 120.0
    width: int = 640
    height: int = 360
    fps: float = FPS
    focal_px: float = 600.0
    host_voice: str = "en-us+m3"
    guest_voice: str = "en+f3"
    turn_min_s: float = 1.0
    turn_max_s: float = 8.0
    audience_snr_db: float | None = None
    music_snr_db: float | None = None
    reactions_per_min: float = 0.0
    cross_talk: float = 0.0
    crf: int = 20
    camera_cuts: bool = False
    split_screen: bool = False
    third_person: bool = False
    guests: int = 1
    guest2_voice: str = "en+m7"

    def __post_init__(self) -> None:
        try:
            validate_show_name(self.show, "show")
        except InvalidIdError as exc:
            raise ConfigError(f"SynthShowConfig.show: {exc}") from None
        problems = []
        if not 1 <= self.n_episodes <= 100_000:
            problems.append(f"n_episodes must be in [1, 100000], got {self.n_episodes}")
        if self.seed < 0:
            problems.append(f"seed must be >= 0, got {self.seed}")
        if not 5.0 <= self.min_duration_s <= self.max_duration_s <= 600.0:
            problems.append(
                "durations must satisfy 5 <= min_duration_s <= max_duration_s <= 600, got "
                f"{self.min_duration_s}..{self.max_duration_s}"
            )
        if self.width < 160 or self.height < 90 or self.width % 2 or self.height % 2:
            problems.append(f"resolution must be even and >= 160x90, got "
                            f"{self.width}x{self.height}")
        if self.fps != FPS:
            # The paper packs 10 frames per word at 25 fps; other rates would need resampling
            # that the ground truth would then have to repeat.
            problems.append(f"fps must be {FPS} (the paper's rate), got {self.fps}")
        if not 100.0 <= self.focal_px <= 5000.0:
            problems.append(f"focal_px must be in [100, 5000], got {self.focal_px}")
        if not 0.5 <= self.turn_min_s < self.turn_max_s <= 20.0:
            problems.append(
                f"turn lengths must satisfy 0.5 <= turn_min_s < turn_max_s <= 20, got "
                f"{self.turn_min_s}..{self.turn_max_s}"
            )
        if self.turn_max_s + 1.0 > self.min_duration_s:
            problems.append(
                f"min_duration_s ({self.min_duration_s}) must exceed turn_max_s + 1 "
                f"({self.turn_max_s + 1}) so that every episode holds at least one full turn"
            )
        if self.split_screen and (self.camera_cuts or self.third_person):
            problems.append("split_screen shows each person in their own room: it cannot be "
                            "combined with camera_cuts or third_person (use separate shows)")
        if self.guests not in (1, 2):
            problems.append(f"guests must be 1 or 2, got {self.guests}")
        if self.guests == 2 and (self.third_person or self.split_screen):
            problems.append("guests = 2 seats the second guest in the third seat: it cannot be "
                            "combined with third_person or split_screen")
        for name in ("audience_snr_db", "music_snr_db"):
            value = getattr(self, name)
            if value is not None and not -10.0 <= value <= 60.0:
                problems.append(f"{name} must be in [-10, 60] dB (or unset), got {value}")
        if not 0.0 <= self.reactions_per_min <= 12.0:
            problems.append(f"reactions_per_min must be in [0, 12], got {self.reactions_per_min}")
        if not 0.0 <= self.cross_talk <= 1.0:
            problems.append(f"cross_talk must be in [0, 1], got {self.cross_talk}")
        if not 0 <= self.crf <= 51:
            problems.append(f"crf must be in [0, 51], got {self.crf}")
        if problems:
            raise ConfigError("SynthShowConfig: " + "; ".join(problems))

    def video_id(self, index: int) -> str:
        """The episode's video id: path-safe and unique per (show, seed, index)."""
        if index < 0:
            raise ConfigError(f"episode index must be >= 0, got {index}")
        return validate_id(f"{self.show}-{self.seed}-e{index:03d}", "video_id")

    def episode_hash(self, index: int) -> str:
        """Content key of episode `index`: every field but n_episodes, plus the code version."""
        from tasks.core.caching import code_version

        fields = asdict(self)
        for name, off in SOUND_OFF.items():  # sound options off = the key of before them
            if fields[name] == off:
                fields.pop(name)
        fields.pop("n_episodes")
        for name in ("camera_cuts", "split_screen", "third_person"):  # filming options: off =
            if not fields[name]:  # the key episodes had before these options existed
                fields.pop(name)
        if fields["guests"] == 1:  # one guest: the key of before the option existed
            fields.pop("guests")
            fields.pop("guest2_voice")
        payload = json.dumps({"fields": fields, "index": index,
                              "version": code_version(GENERATOR_MODULE)},
                             sort_keys=True)
        return hashlib.sha256(payload.encode()).hexdigest()[:16]

    @property
    def broadcast_sound(self) -> bool:
        """Whether any broadcast-sound option is on."""
        return any(getattr(self, name) != off for name, off in SOUND_OFF.items())

    def rng(self, index: int, stream: int) -> np.random.Generator:
        """The independent random stream `stream` of episode `index`."""
        return np.random.default_rng(np.random.SeedSequence([self.seed, index, stream]))
