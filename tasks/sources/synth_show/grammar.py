"""The Synth Show's gesture grammar: what each person does, and why, frame by frame.

The grammar gives the listening and speaking models real structure to learn (docs/design.md "The
Synth Show") and records every rule that fired in the ground truth (`GestureEvent`).

Speaker rules (triggered by the words being spoken; the stroke peaks near the word's onset):

==================  =====================================================  ==================
rule                trigger                                                motion
==================  =====================================================  ==================
``self_touch``      self-reference: i, me, my, mine, myself, we, our, us   dominant hand to
                                                                           chest ("we": both)
``point_you``       address: you, your, yours, yourself                    the hand on the
                                                                           listener's side opens
                                                                           toward them, torso
                                                                           turns to the listener
``arms_wide``       size/quantity: big, huge, whole, hundreds, thousand,   both arms spread
                    million, many, lots, all, ...
``hands_close``     small: little, tiny, small, few, short, narrow         hands together in
                                                                           front
``palms_up``        last word of a question                                both forearms out,
                                                                           palms up, head tilt
``head_shake``      negation: no, not, never, nothing, nobody, none        head shakes
``speaker_nod``     affirmation: yes, yeah, right, exactly, sure, ...      head nods
``beat``            a stressed content word (>= 5 letters, not a function  dominant forearm
                    word) when no other rule fired, with the persona's     strokes down
                    beat probability
``lean_in``         the start of one's own turn                            torso leans forward
==================  =====================================================  ==================

Listener rules (triggered by the speaker's timing and gestures):

==================  =====================================================  ==================
``listener_nod``    a pause >= 0.2 s between the speaker's words, or the   head nods after the
                    end of a speaker's sentence (persona nod probability)  persona's lag
``mirror``          the speaker's ``arms_wide``, ``self_touch`` or         the same gesture at
                    ``hands_close`` (persona mirror probability)           half amplitude,
                                                                           0.5-1.0 s later
``attend_lean``     the speaker asks a question                            leans in and tilts
                                                                           the head until the
                                                                           listener's own turn
==================  =====================================================  ==================

State (not events): listeners look at the speaker, speakers look at the listener and now and
then at the audience; everyone breathes and sways slightly; the mouth opens with the speaker's
audio level.

Personas: the host is right-handed, gestures larger and more often, nods more and mirrors more;
the guest is left-handed, calmer, leans forward when listening. Per episode every persona value
is jittered (amplitude x0.8-1.2, probabilities +-0.1, lags, timing jitter sd 30-80 ms), and each
event draws its own amplitude and onset jitter.

Pose gestures blend the body toward a target (attack, hold, release with smoothstep ramps);
additive gestures (nods, shakes, beats) add an oscillation on top. A later pose gesture takes
over from an earlier one smoothly, but only once the earlier one has reached its stroke (+0.1 s):
a trigger that arrives sooner is skipped (and not recorded).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from storage_schemas.core.vocab import GUEST, HOST, ROLES
from tasks.sources.synth_show.body import arm_channels, channel, rest_pose

SELF_WORDS = frozenset({"i", "me", "my", "mine", "myself", "we", "our", "us"})
YOU_WORDS = frozenset({"you", "your", "yours", "yourself"})
BIG_WORDS = frozenset({
    "big", "huge", "enormous", "massive", "giant", "whole", "entire", "wide", "tall", "long",
    "hundred", "hundreds", "thousand", "thousands", "million", "many", "lots", "all",
    "everything", "everybody",
})
SMALL_WORDS = frozenset({"little", "tiny", "small", "few", "short", "narrow", "bit"})
NEGATION_WORDS = frozenset({"no", "not", "never", "nothing", "nobody", "none", "nope"})
AFFIRM_WORDS = frozenset({
    "yes", "yeah", "right", "exactly", "sure", "absolutely", "definitely", "true", "okay",
})
FUNCTION_WORDS = frozenset({
    "about", "after", "again", "because", "before", "being", "could", "every", "first", "their",
    "there", "these", "thing", "think", "those", "through", "under", "until", "where", "which",
    "while", "would", "should", "really", "still", "even", "when", "what", "that", "this",
    "with", "from", "have", "were", "they", "then", "than", "just", "also", "into", "honestly",
})

SPEAKER_RULES = ("self_touch", "point_you", "arms_wide", "hands_close", "palms_up",
                 "head_shake", "speaker_nod", "beat", "lean_in")
LISTENER_RULES = ("listener_nod", "mirror", "attend_lean")
RULES = SPEAKER_RULES + LISTENER_RULES


@dataclass(frozen=True)
class Word:
    """A spoken word on the episode's time line."""

    text: str  # normalised: lower case, no punctuation
    raw: str
    start_s: float
    end_s: float
    speaker: str
    turn_index: int
    sentence_index: int  # global across the episode
    sentence_end: bool
    question: bool  # the word's sentence is a question


@dataclass(frozen=True)
class Turn:
    """A speaker turn: the speech span of one speaker between changes of speaker."""

    index: int
    speaker: str
    start_s: float
    end_s: float


@dataclass(frozen=True)
class Persona:
    """How one person behaves (drawn per episode around the role's base persona)."""

    dominant: str  # "left" | "right" arm
    amplitude: float
    beat_prob: float
    nod_prob: float
    mirror_prob: float
    nod_lag_s: float
    jitter_s: float
    listen_lean: float  # torso pitch while listening (radians)
    glance_prob: float  # chance per sentence to look at the audience while speaking


@dataclass(frozen=True)
class GestureEvent:
    """One rule firing: who, which rule, when, how strongly, and what triggered it."""

    role: str
    rule: str
    start_s: float
    end_s: float
    amplitude: float
    trigger: str | None  # the word, or None for timing-triggered rules
    word_index: int  # index of the trigger word in the episode, -1 if none
    reacting_to: str | None  # the speaker whose behaviour a listener rule reacts to


def draw_personas(rng: np.random.Generator) -> dict[str, Persona]:
    """The host's and guest's personas for one episode."""
    def jitter(value: float, spread: float) -> float:
        return float(np.clip(value + rng.uniform(-spread, spread), 0.0, 1.0))

    host = Persona(
        dominant="right", amplitude=float(rng.uniform(0.95, 1.2)), beat_prob=jitter(0.75, 0.1),
        nod_prob=jitter(0.8, 0.1), mirror_prob=jitter(0.55, 0.1),
        nod_lag_s=float(rng.uniform(0.12, 0.3)), jitter_s=float(rng.uniform(0.03, 0.08)),
        listen_lean=float(rng.uniform(-0.04, 0.0)), glance_prob=jitter(0.35, 0.1),
    )
    guest = Persona(
        dominant="left", amplitude=float(rng.uniform(0.75, 0.95)), beat_prob=jitter(0.5, 0.1),
        nod_prob=jitter(0.6, 0.1), mirror_prob=jitter(0.35, 0.1),
        nod_lag_s=float(rng.uniform(0.2, 0.4)), jitter_s=float(rng.uniform(0.03, 0.08)),
        listen_lean=float(rng.uniform(0.06, 0.12)), glance_prob=jitter(0.15, 0.1),
    )
    return {HOST: host, GUEST: guest}


@dataclass(frozen=True)
class _Pose:
    """A pose gesture: arm targets (degrees) for `arms`, optional body targets (radians)."""

    arms: str  # "dominant" | "both" | "partner" (the arm on the listener's side)
    flex: float
    abd: float
    twist: float
    elbow: float
    attack: float
    hold: float
    release: float
    torso_yaw_to_partner: float = 0.0
    head_roll: float = 0.0


POSES = {
    "self_touch": _Pose("dominant", 28, 8, 80, 118, 0.28, 0.30, 0.35),
    "point_you": _Pose("partner", 55, 38, 10, 25, 0.25, 0.30, 0.35, torso_yaw_to_partner=0.12),
    "arms_wide": _Pose("both", 32, 58, -25, 32, 0.30, 0.35, 0.40),
    "hands_close": _Pose("both", 42, 4, 62, 88, 0.25, 0.30, 0.35),
    "palms_up": _Pose("both", 28, 32, -35, 78, 0.25, 0.35, 0.40, head_roll=0.12),
}
MIRRORED = ("arms_wide", "self_touch", "hands_close")
STROKE_GUARD_S = 0.1  # a pose gesture cannot be taken over until this long after its stroke


def word_rule(word: Word, last_of_question: bool) -> str | None:
    """The speaker rule a word triggers, before probabilities (None: no rule or maybe a beat)."""
    if word.text in SELF_WORDS:
        return "self_touch"
    if word.text in YOU_WORDS:
        return "point_you"
    if word.text in BIG_WORDS:
        return "arms_wide"
    if word.text in SMALL_WORDS:
        return "hands_close"
    if last_of_question:
        return "palms_up"
    if word.text in NEGATION_WORDS:
        return "head_shake"
    if word.text in AFFIRM_WORDS:
        return "speaker_nod"
    return None


def is_stressed(word: Word) -> bool:
    """Content words of >= 5 letters carry the sentence stress that beats fall on."""
    return len(word.text) >= 5 and word.text not in FUNCTION_WORDS


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def envelope(t: np.ndarray, start: float, attack: float, hold: float, release: float):
    """0 -> 1 over `attack`, 1 for `hold`, 1 -> 0 over `release` (smoothstep ramps)."""
    rise = _smoothstep((t - start) / attack)
    fall = 1.0 - _smoothstep((t - start - attack - hold) / release)
    return np.minimum(rise, fall)


def _other(role: str) -> str:
    return "guest" if role == HOST else "host"


def _smooth(x: np.ndarray, width: int) -> np.ndarray:
    if width <= 1:
        return x
    kernel = np.hanning(width + 2)[1:-1]
    kernel /= kernel.sum()
    pad = width // 2
    padded = np.pad(x, (pad, width - 1 - pad), mode="edge")
    return np.convolve(padded, kernel, mode="valid")


class _Planner:
    """Collects events for one episode under the one-pose-gesture-at-a-time rule."""

    def __init__(self, personas: dict[str, Persona], rng: np.random.Generator) -> None:
        self.personas = personas
        self.rng = rng
        self.events: list[GestureEvent] = []
        self.busy_until = {HOST: -1.0, GUEST: -1.0}

    def pose(self, role: str, rule: str, stroke_s: float, amplitude: float,
             trigger: Word | None, word_index: int, reacting_to: str | None) -> bool:
        spec = POSES[rule]
        start = stroke_s - spec.attack + self.rng.normal(0.0, self.personas[role].jitter_s)
        if start < self.busy_until[role]:
            return False
        end = start + spec.attack + spec.hold + spec.release
        self.busy_until[role] = start + spec.attack + STROKE_GUARD_S
        self.events.append(GestureEvent(role, rule, float(start), float(end), float(amplitude),
                                        trigger.text if trigger else None, word_index,
                                        reacting_to))
        return True

    def add(self, role: str, rule: str, start: float, duration: float, amplitude: float,
            trigger: Word | None, word_index: int, reacting_to: str | None) -> None:
        start += self.rng.normal(0.0, self.personas[role].jitter_s)
        self.events.append(GestureEvent(role, rule, float(start), float(start + duration),
                                        float(amplitude), trigger.text if trigger else None,
                                        word_index, reacting_to))


def plan_events(
    turns: list[Turn], words: list[Word], personas: dict[str, Persona], rng: np.random.Generator
) -> list[GestureEvent]:
    """Apply the grammar's rules to the episode's words and turns; events sorted by start."""
    plan = _Planner(personas, rng)
    for turn in turns:
        plan.add(turn.speaker, "lean_in", turn.start_s - 0.2, turn.end_s - turn.start_s + 0.4,
                 personas[turn.speaker].amplitude, None, -1, None)
    for i, word in enumerate(words):
        role, listener = word.speaker, _other(word.speaker)
        persona, listener_persona = personas[role], personas[listener]
        amp = persona.amplitude * float(rng.uniform(0.8, 1.2))
        rule = word_rule(word, word.sentence_end and word.question)
        if rule in POSES:
            stroke = word.end_s if rule == "palms_up" else word.start_s + 0.08
            fired = plan.pose(role, rule, stroke, min(amp, 1.1), word, i, None)
            if fired and rule in MIRRORED and rng.random() < listener_persona.mirror_prob:
                _mirror(plan, listener, rule, stroke + float(rng.uniform(0.5, 1.0)), word, i,
                        role)
        elif rule == "head_shake":
            plan.add(role, rule, word.start_s, 0.6, 0.22 * amp, word, i, None)
        elif rule == "speaker_nod":
            plan.add(role, rule, word.start_s, 0.5, 0.16 * amp, word, i, None)
        elif is_stressed(word) and rng.random() < persona.beat_prob:
            plan.add(role, "beat", word.start_s - 0.05, 0.35, amp, word, i, None)
        if word.question and word.sentence_end:
            plan.add(listener, "attend_lean", word.start_s, 1.5,
                     listener_persona.amplitude, word, i, role)
        # Listener nods: at sentence ends and at pauses in the speaker's flow.
        following = words[i + 1] if i + 1 < len(words) else None
        pause = (following.start_s - word.end_s) if following and \
            following.speaker == role else None
        if (word.sentence_end or (pause is not None and pause >= 0.2)) and \
                rng.random() < listener_persona.nod_prob:
            plan.add(listener, "listener_nod", word.end_s + listener_persona.nod_lag_s, 0.7,
                     0.18 * listener_persona.amplitude, word, i, role)
    return sorted(plan.events, key=lambda e: (e.start_s, e.role, e.rule))


def _mirror(plan: _Planner, listener: str, rule: str, stroke: float, word: Word, index: int,
            speaker: str) -> None:
    """The listener copies the speaker's pose gesture at half amplitude (recorded as `mirror`)."""
    spec = POSES[rule]
    start = stroke - spec.attack
    if start < plan.busy_until[listener]:
        return
    plan.busy_until[listener] = start + spec.attack + STROKE_GUARD_S
    plan.events.append(GestureEvent(listener, "mirror", float(start),
                                    float(start + spec.attack + spec.hold + spec.release), 0.5,
                                    word.text, index, speaker))


def animate(
    events: list[GestureEvent],
    turns: list[Turn],
    words: list[Word],
    personas: dict[str, Persona],
    partner_sign: dict[str, float],
    mouth: dict[str, np.ndarray],
    n_frames: int,
    fps: float,
    rng: np.random.Generator,
) -> dict[str, np.ndarray]:
    """Per role, (n_frames, N_CHANNELS) pose channels from the state and the events."""
    t = np.arange(n_frames) / fps
    out = {}
    for role in ROLES:
        persona, sign = personas[role], partner_sign[role]
        pose = np.tile(rest_pose(), (n_frames, 1))
        speaking = np.zeros(n_frames)
        for turn in turns:
            if turn.speaker == role:
                speaking[(t >= turn.start_s) & (t < turn.end_s)] = 1.0
        speaking_s = _smooth(speaking, int(0.4 * fps))
        # Gaze: toward the partner, less so while speaking; glances at the audience.
        gaze = sign * (0.30 - 0.12 * speaking_s)
        for word in words:
            if word.speaker == role and word.sentence_end and rng.random() < persona.glance_prob:
                gaze = gaze - sign * 0.45 * envelope(t, word.start_s - 0.4, 0.25, 0.5, 0.3)
        pose[:, channel("head_yaw")] += gaze
        pose[:, channel("torso_pitch")] += (1.0 - speaking_s) * persona.listen_lean
        # Breathing and sway: slow sinusoids with random phases (not events: always on).
        phases = rng.uniform(0, 2 * np.pi, 4)
        pose[:, channel("torso_pitch")] += 0.012 * np.sin(2 * np.pi * 0.25 * t + phases[0])
        pose[:, channel("head_roll")] += 0.03 * np.sin(2 * np.pi * 0.11 * t + phases[1])
        pose[:, channel("head_pitch")] += 0.03 * np.sin(2 * np.pi * 0.07 * t + phases[2])
        pose[:, channel("torso_roll")] += 0.015 * np.sin(2 * np.pi * 0.05 * t + phases[3])
        for event in events:
            if event.role == role:
                _apply_event(pose, event, persona, sign, t)
        pose[:, channel("mouth")] = mouth[role]
        out[role] = pose
    return out


def _arm_sides(persona: Persona, arms: str, sign: float) -> tuple[str, ...]:
    if arms == "dominant":
        return (persona.dominant,)
    if arms == "partner":
        # the partner sits at the person's left when turning toward them is a negative yaw
        return ("left",) if sign < 0 else ("right",)
    return ("left", "right")


def _apply_event(pose: np.ndarray, event: GestureEvent, persona: Persona, sign: float,
                 t: np.ndarray) -> None:
    """Blend a pose gesture in, or add an additive gesture's motion (in place)."""
    a = event.amplitude
    local = t - event.start_s
    span = event.end_s - event.start_s
    active = (local >= 0) & (local <= span)
    if not active.any():
        return
    if event.rule in POSES or event.rule == "mirror":
        spec = POSES[event.rule] if event.rule in POSES else POSES[_mirrored_pose(event)]
        w = envelope(t, event.start_s, spec.attack, spec.hold, spec.release) * a
        for side in _arm_sides(persona, spec.arms, sign):
            for col, target in zip(arm_channels(side),
                                   (spec.flex, spec.abd, spec.twist, spec.elbow), strict=True):
                pose[:, col] += w * (np.radians(target) - pose[:, col])
        pose[:, channel("torso_yaw")] += w * sign * spec.torso_yaw_to_partner
        pose[:, channel("head_roll")] += w * sign * spec.head_roll
        return
    phase = np.clip(local / span, 0.0, 1.0)
    bell = np.sin(np.pi * phase) * active
    if event.rule in ("listener_nod", "speaker_nod"):
        # Two down-up cycles under a bell: the head dips, comes back, dips again.
        pose[:, channel("head_pitch")] += a * bell * (1 - np.cos(4 * np.pi * phase)) / 2
    elif event.rule == "head_shake":
        pose[:, channel("head_yaw")] += a * bell * np.sin(6 * np.pi * phase)
    elif event.rule == "beat":
        flex, _, _, elbow = arm_channels(persona.dominant)
        stroke = np.sin(np.pi * phase) ** 2 * active
        pose[:, elbow] += a * np.radians(22) * stroke
        pose[:, flex] += a * np.radians(10) * stroke
        pose[:, channel("head_pitch")] += 0.04 * a * stroke
    elif event.rule == "lean_in":
        ramp = envelope(t, event.start_s, 0.3, max(span - 0.7, 0.0), 0.4)
        pose[:, channel("torso_pitch")] += 0.07 * a * ramp
    elif event.rule == "attend_lean":
        ramp = envelope(t, event.start_s, 0.4, max(span - 0.9, 0.0), 0.5)
        pose[:, channel("torso_pitch")] += 0.08 * a * ramp
        pose[:, channel("head_roll")] += 0.1 * sign * a * ramp


def _mirrored_pose(event: GestureEvent) -> str:
    """Which pose a `mirror` event copies: the pose rule of the same trigger word."""
    if event.trigger in SELF_WORDS:
        return "self_touch"
    if event.trigger in SMALL_WORDS:
        return "hands_close"
    return "arms_wide"

