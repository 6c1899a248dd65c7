"""Settings of speaker segmentation (paper IV-A): the manifest's `[segmentation]` table."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from storage_schemas.core.errors import ConfigError
from storage_schemas.core.vocab import MAX_GUESTS

SAMPLE_RATE = 16_000
# Speaker embedders `SegmentationConfig.embedder` may name (tasks/audio/speakers/embedders.py).
EmbedderName = Literal["resemblyzer", "campplus"]
EMBEDDER_NAMES: tuple[str, ...] = ("resemblyzer", "campplus")
# `host_match` per embedder, midway between the enrollment's similarity to the host's own voice
# and to another's (embedded from other LibriSpeech utterances: resemblyzer own 0.85-0.97,
# another's 0.53-0.75; CAM++ own 0.81-0.95, another's 0.47-0.65).
HOST_MATCH = {"resemblyzer": 0.86, "campplus": 0.72}


@dataclass(frozen=True)
class SegmentationConfig:
    """How audio is cut into speaker turns (manifest `[segmentation]`)."""

    # The speaker embedder: "resemblyzer" (GE2E, 256-D) or "campplus" (3D-Speaker's CAM++,
    # 192-D, from the senko wheel): half resemblyzer's equal error rate on LibriSpeech windows
    # at about a fifth of its speed (README "Speaker segmentation", embedders).
    embedder: EmbedderName = "resemblyzer"
    # silero-vad speech probability threshold; 0.5 is silero's own default.
    vad_threshold: float = 0.5
    # Embedding window lengths, scored together: a 1.6 s window (resemblyzer's training length)
    # tells voices apart best, a 1.0 s one places changes more precisely and still separates
    # sub-second turns ("Hello?"). On the real sample, two scales beat either alone
    # (tests/benchmarks/bench_speakers.py). The shortest length votes everywhere; a longer
    # window only where the shorter ones inside it agree on the voice (`pure_windows`).
    windows_s: tuple[float, ...] = (1.0, 1.6)
    # Window step.
    hop_s: float = 0.2
    # Resolution of the smoothed labels; windows' scores are overlap-added onto this grid.
    frame_s: float = 0.05
    # Cost of switching speaker in the Viterbi pass, in cosine-similarity margin x frames.
    switch_penalty: float = 0.2
    # A cut is moved to the quietest point within this distance of the label change.
    pause_search_s: float = 0.3
    # Guests the show has (manifest `[show] guests`, default 1): voices beyond the host and
    # these are third voices (`other`); several guests are told apart (guest, guest2, ...).
    guests: int = 1
    # The host is the voice closest to the enrollment by at least this cosine margin over the
    # next voice; otherwise the video's verdict is "host not found". Relative: noise and the
    # channel move every voice's similarity together (tests/benchmarks/bench_speakers_broadcast.py).
    host_margin: float = 0.05
    # The voice named host must also resemble the enrollment more than the video's other
    # people do: where the enrollment (laid in the video's own background noise) lies between
    # another voice's enrollment-length pieces (0) and the voice's own (1)
    # (`verification.host_evidence`); below this, "host not found". Chosen from a first
    # measurement: a stranger's enrollment at most 0.01 (20 clean dialogues), the host's own
    # at least 0.63 (7 clean) and 0.39 (10 at 10 dB babble); 0.2 lies between (README
    # "Speaker segmentation"). None turns the test off (the margin alone decides).
    host_evidence: float | None = 0.2
    # Only when the video has one voice: it is the host's when at least this similar to the
    # enrollment (resemblyzer: the host's own voice 0.91-0.97 on clean audio, another's
    # 0.57-0.82). Unset: the embedder's own (0.86 for resemblyzer, 0.72 for CAM++).
    host_match: float | None = None
    # Voices looked for beyond the host and the manifest's guests (third voices, `other`).
    extra_voices: int = 2
    # A cluster with less speech than this is not a person (a laugh, a cough, a split-off
    # backchannel, or one voice split in two: 6.6 s of one speaker of the real sample alone
    # clustered as 2.8 + 3.0 s): it joins its nearest voice.
    min_voice_s: float = 4.0
    # Speech unlike the voice it was given (laughter, applause, music, a third voice close to a
    # main one) is `other`: below that voice's median similarity by this many robust
    # deviations, for at least `min_unknown_s` (1.0 s took 1.4 s around the real sample's overlap
    # from a speaker: tests/benchmarks/bench_speakers.py). 0 turns the rule off.
    unknown_z: float = 3.0
    min_unknown_s: float = 1.5
    # A change of speaker with no pause at it (the VAD never falls to silence within
    # `pause_search_s`) is where two people speak at once: so much either side of the cut
    # becomes a clip of its own, dropped as overlap, so no kept clip holds both voices
    # (tests/benchmarks/bench_speakers_broadcast.py, condition `overlap`). 0 turns it off.
    overlap_guard_s: float = 0.5
    # Loud sound the VAD does not call speech (laughter, applause, music: 10 dB over the
    # room's floor, within 25 dB of the speech) for this long or longer is cut out of the
    # turns as a clip of its own, dropped as non-speech (`speech.loud_non_speech`); a silence
    # stays in its turn. 0 turns it off.
    min_sound_s: float = 0.5
    # Clips shorter than this are kept in the table but dropped (too short to learn a gesture).
    min_clip_s: float = 1.0
    # Longer turns are split at their deepest pause so one clip never exceeds this.
    max_clip_s: float = 20.0
    # Windows clustered at most (an even subsample of longer videos; all are scored).
    max_cluster_windows: int = 600
    # Threads for torch inside one task; parallelism comes from running videos side by side.
    torch_threads: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "windows_s", tuple(float(w) for w in self.windows_s))
        if self.embedder not in EMBEDDER_NAMES:
            raise ConfigError(f"segmentation config: embedder={self.embedder!r} must be one of "
                              f"{list(EMBEDDER_NAMES)}")
        problems = []
        if not 0 < self.vad_threshold < 1:
            problems.append(f"vad_threshold={self.vad_threshold} must lie in (0, 1)")
        if not self.windows_s or not all(0.3 <= w <= 3.0 for w in self.windows_s):
            problems.append(f"windows_s={list(self.windows_s)}: one or more lengths in "
                            "[0.3, 3.0] seconds")
        if not 0 < self.hop_s <= min(self.windows_s or (0,)):
            problems.append(f"hop_s={self.hop_s} must lie in (0, shortest window]")
        if not 0 < self.frame_s <= self.hop_s:
            problems.append(f"frame_s={self.frame_s} must lie in (0, hop_s]")
        if self.switch_penalty < 0:
            problems.append(f"switch_penalty={self.switch_penalty} must be >= 0")
        if self.pause_search_s < 0:
            problems.append(f"pause_search_s={self.pause_search_s} must be >= 0")
        if self.host_match is not None and not -1 <= self.host_match <= 1:
            problems.append(f"host_match={self.host_match} must lie in [-1, 1]")
        if not 1 <= self.guests <= MAX_GUESTS:
            problems.append(f"guests={self.guests} must lie in [1, {MAX_GUESTS}]")
        if self.host_evidence is not None and not -1 <= self.host_evidence <= 1:
            problems.append(f"host_evidence={self.host_evidence} must lie in [-1, 1] (or be "
                            "unset: no test)")
        if not 0 <= self.host_margin < 1:
            problems.append(f"host_margin={self.host_margin} must lie in [0, 1)")
        if not 0 <= self.extra_voices <= 5:
            problems.append(f"extra_voices={self.extra_voices} must lie in [0, 5]")
        if self.unknown_z < 0 or self.min_unknown_s < 0:
            problems.append(f"unknown_z={self.unknown_z}, min_unknown_s={self.min_unknown_s}: "
                            "both must be >= 0")
        if self.min_sound_s < 0:
            problems.append(f"min_sound_s={self.min_sound_s} must be >= 0")
        if self.overlap_guard_s < 0:
            problems.append(f"overlap_guard_s={self.overlap_guard_s} must be >= 0")
        if self.min_voice_s < 0:
            problems.append(f"min_voice_s={self.min_voice_s} must be >= 0")
        if self.min_clip_s < 0 or self.max_clip_s <= self.min_clip_s:
            problems.append(
                f"min_clip_s={self.min_clip_s}, max_clip_s={self.max_clip_s}: need "
                "0 <= min_clip_s < max_clip_s"
            )
        if self.max_cluster_windows < 10:
            problems.append(f"max_cluster_windows={self.max_cluster_windows} must be >= 10")
        if self.torch_threads < 1:
            problems.append(f"torch_threads={self.torch_threads} must be >= 1")
        if problems:
            raise ConfigError("segmentation config: " + "; ".join(problems))

    @property
    def one_voice_host_match(self) -> float:
        """`host_match`, or the embedder's own when it is unset."""
        return HOST_MATCH[self.embedder] if self.host_match is None else self.host_match

    @classmethod
    def from_mapping(cls, values: dict[str, object], where: str) -> SegmentationConfig:
        """Build from a manifest table, strictly (tasks.core.config_fields): unknown keys and
        values of the wrong type are errors naming `where` and the field. `guests` is set in
        the manifest's [show] table, not here."""
        from tasks.core.config_fields import from_table

        if "guests" in values:
            raise ConfigError(f"{where}: `guests` belongs to the [show] table "
                              "(`[show] guests = 2`), not to [segmentation]")
        return from_table(cls, values, where)
