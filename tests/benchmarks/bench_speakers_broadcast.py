"""Speaker segmentation on real voices under broadcast conditions, beside a simple baseline.

Dialogues are built from real read speech (../shared/fixtures/audio/librispeech, LibriSpeech,
CC BY 4.0): the three `long/` speakers (533 F, 1998 F, 1688 M, ~70 s each) are the host and the
guest(s); their utterances are cut at their own pauses into turns of 1.5-9 s, with backchannels
of 0.5-1.5 s from the listener between two turns of the speaker. The host's enrollment is one
held-out utterance of the host (never in the dialogue). The 40 one-utterance speakers make the
third voices and the crowd. Every ordered pair of the three long speakers is used in turn
(two same-sex, four mixed-sex), each dialogue with its own turn lengths, gaps and utterances.

Conditions (the truth is exact: every turn's samples are placed by this script):
- clean;
- babble20 / babble15 / babble10: a crowd of `--crowd` (16) other voices talking at once plus
  stationary noise, at 20, 15 and 10 dB below the dialogue's speech;
- overlap: 3-4 changes of turn where the next speaker starts 0.3-0.5 s early;
- third: a third voice (one of the 40) with 3-4 turns of 2-7 s;
- two_guests: host and two guests (all three long speakers), guest-to-guest changes included;
- enroll3s: clean, enrollment cut to its first 3 s;
- absent: clean, enrolled with a voice that is not in the dialogue (the host is absent);
- absent_babble10: the same stranger's enrollment, the dialogue under babble10;
- events: 6-9 broadcast sounds between turns (audience laughter and applause, a band's
  music sting; 1-4 s each, at -6 to +3 dB of the speech) and a music bed 15 dB under the
  first 30 s (the Synth Show's procedural sounds, tasks/sources/synth_show/sounds.py).

Scored per dialogue: frame label accuracy over single-speaker speech (two guests: the better of
the two namings of the guests), boundary F1 at +-0.5 s (with broadcast sounds also
`boundary_f1_in_pause`: a cut anywhere in the pause around a change, +-0.5 s, is right), the
share of overlapped speech (two voices at once) inside kept clips and of single-voice speech
dropped as overlap, the share of the broadcast sounds' time inside kept clips and of the main
voices' speech not kept, collapsed (the output gives >= 97% of the speech to one role while the
truth has two voices with >= 15% each), the third voice's time labelled `other` and the
host/guest time labelled `other`, F1 of guest-to-guest changes, the video verdict, the
calibration of the per-clip confidence (clip accuracy per confidence bin, expected calibration
error over clips, the accuracy of the least confident fifth of clips against the rest; per
condition and pooled over all), accuracy of same-sex and mixed-sex pairs apart, and CPU time as
real-time factor per core (torch on one thread, so process time is one core's time).

The simple baseline: resemblyzer embeddings of 1.6 s windows (hop 0.4 s) inside the same VAD's
speech, agglomerative clustering (cosine, average linkage) into two, the cluster nearer the
enrollment is the host, each frame takes the label of the nearest window, and consecutive turns
meet in the middle of the pause between them (as the project's do).

Run: .venv/bin/python tests/benchmarks/bench_speakers_broadcast.py [--dialogues 20]
     [--conditions clean,babble15,...]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

FIXTURES = Path(__file__).resolve().parents[2].parent / "shared" / "fixtures" / "audio"
SR = 16_000
LONG_SEX = {"533": "F", "1998": "F", "1688": "M"}
PAIRS = [("533", "1688"), ("1998", "533"), ("1688", "1998"), ("1688", "533"), ("533", "1998"),
         ("1998", "1688")]
CONDITIONS = ("clean", "babble20", "babble15", "babble10", "overlap", "third", "two_guests",
              "enroll3s", "absent", "absent_babble10", "events")
EVENT_KINDS = ("laughter", "applause", "music")
TOLERANCE_S = 0.5


# --------------------------------------------------------------------------------------------
# Real voices


@dataclass
class Voices:
    long: dict[str, list[np.ndarray]]  # speaker -> utterances (10 each)
    pool: list[tuple[str, str, np.ndarray]]  # (speaker, sex, utterance)


def load_voices() -> Voices:
    from tasks.audio.decode import decode_audio_file

    root = FIXTURES / "librispeech"
    long: dict[str, list[np.ndarray]] = {}
    for path in sorted((root / "long").glob("*.flac")):
        long.setdefault(path.name.split("-")[0], []).append(decode_audio_file(path).samples)
    sexes = dict(line.split("\t")[::2] for line in (root / "speakers.tsv").read_text()
                 .splitlines()[1:] if line.strip())
    pool = [(name.split("-")[0], sexes[name], decode_audio_file(root / name).samples)
            for name in sorted(sexes)]
    return Voices(long, pool)


def phrases(wav: np.ndarray, min_pause_s: float = 0.12) -> list[tuple[int, int]]:
    """[start, end) sample spans of speech between pauses (20 ms frames 30 dB below the peak)."""
    hop = SR // 50
    n = len(wav) // hop
    energy = 10 * np.log10(np.mean(wav[:n * hop].reshape(n, hop) ** 2, axis=1) + 1e-12)
    active = energy > energy.max() - 30
    spans, start, quiet = [], None, 0
    for i, a in enumerate([*active, False]):
        if a:
            if start is None:
                start = i
            quiet = 0
        elif start is not None:
            quiet += 1
            if quiet * hop >= min_pause_s * SR or i == n:
                spans.append((start * hop, (i - quiet + 1) * hop))
                start, quiet = None, 0
    return [(a, b) for a, b in spans if b - a >= 0.25 * SR]


@dataclass
class Piece:
    """A run of one speaker's audio to place in a dialogue (truth = its active span)."""

    speaker: str
    wav: np.ndarray


class Talker:
    """Hands out a speaker's audio turn by turn, in order, cut at the speaker's own pauses."""

    def __init__(self, utterances: list[np.ndarray], rng: np.random.Generator,
                 passes: int = 2) -> None:
        # ~70 s per speaker is one minute of talk each; a second pass over the same phrases
        # in another order makes the 2-4 min dialogues of a talk-show segment.
        self.units: list[np.ndarray] = []
        for _ in range(passes):
            for k in rng.permutation(len(utterances)):
                wav = utterances[k]
                self.units += [wav[a:b] for a, b in phrases(wav)]
        self.pos = 0

    def left(self) -> int:
        return len(self.units) - self.pos

    def turn(self, target_s: float) -> np.ndarray | None:
        """Consecutive phrases, joined by 0.1-0.3 s pauses, up to about `target_s`."""
        if self.pos >= len(self.units):
            return None
        parts, total = [], 0.0
        while self.pos < len(self.units) and (not parts or total < target_s):
            unit = self.units[self.pos]
            if parts and total + len(unit) / SR > target_s * 1.4:
                break
            if parts:
                parts.append(np.zeros(int(0.15 * SR), np.float32))
            parts.append(unit)
            total += len(unit) / SR
            self.pos += 1
        return np.concatenate(parts)

    def backchannel(self, rng: np.random.Generator) -> np.ndarray | None:
        """0.5-1.5 s from the start of the next phrase (a short 'yes, right'), faded."""
        if self.pos >= len(self.units):
            return None
        unit = self.units[self.pos]
        n = min(len(unit), int(rng.uniform(0.5, 1.5) * SR))
        self.units[self.pos] = unit[n:] if len(unit) - n > 0.3 * SR else unit[:0]
        if len(self.units[self.pos]) == 0:
            self.pos += 1
        piece = unit[:n].copy()
        fade = min(int(0.03 * SR), n // 4)
        piece[-fade:] *= np.linspace(1, 0, fade)
        return piece


@dataclass
class Dialogue:
    name: str
    audio: np.ndarray
    enrollment: np.ndarray
    truth: list[tuple[float, float, str]]  # (start_s, end_s, role)
    guests: int = 1
    main_roles: tuple[str, ...] = ("host", "guest")
    sexes: str = ""
    events: list[tuple[float, float, str]] = field(default_factory=list)  # non-speech sounds


def _place(pieces: list[tuple[str, np.ndarray, float]]) -> tuple[np.ndarray, list]:
    """Lay pieces (role, wav, gap before in s; negative = overlap) end to end."""
    cursor, placed = int(0.5 * SR), []
    for role, wav, gap in pieces:
        start = max(int(0.2 * SR), cursor + int(gap * SR))
        placed.append((start, role, wav))
        cursor = start + len(wav)
    audio = np.zeros(cursor + int(0.5 * SR), np.float32)
    truth = []
    for start, role, wav in placed:
        audio[start:start + len(wav)] += wav
        truth.append((start / SR, (start + len(wav)) / SR, role))
    return audio, truth


def build_dialogue(voices: Voices, index: int, condition: str) -> Dialogue:
    rng = np.random.default_rng(1000 + index)
    host_id, guest_id = PAIRS[index % len(PAIRS)]
    held_out = int(rng.integers(len(voices.long[host_id])))
    host_utts = [u for k, u in enumerate(voices.long[host_id]) if k != held_out]
    enrollment = voices.long[host_id][held_out]
    enrollment = enrollment[: int(10 * SR)]  # 10 s at most: a typical manifest span
    talkers = {"host": Talker(host_utts, rng), "guest": Talker(voices.long[guest_id], rng)}
    roles = ["host", "guest"]
    sexes = LONG_SEX[host_id] + LONG_SEX[guest_id]
    if condition == "two_guests":
        third_id = next(s for s in LONG_SEX if s not in (host_id, guest_id))
        # One pass over each voice's audio, so the show stays 2-4 min.
        talkers = {"host": Talker(host_utts, rng, 1),
                   "guest": Talker(voices.long[guest_id], rng, 1),
                   "guest2": Talker(voices.long[third_id], rng, 1)}
        roles.append("guest2")
        sexes += LONG_SEX[third_id]
    pieces: list[tuple[str, np.ndarray, float]] = []
    speaker = "host"
    while sum(t.left() > 0 for t in talkers.values()) >= 2:
        # Guests talk more than the host: the host's turns are shorter.
        wav = talkers[speaker].turn(rng.uniform(1.5, 6.0) if speaker == "host"
                                    else rng.uniform(2.0, 10.0))
        if wav is None:
            speaker = next(r for r in roles if talkers[r].left() > 0)
            continue
        pieces.append((speaker, wav, rng.uniform(0.15, 0.7)))
        if rng.random() < 0.25:  # the listener's backchannel, then the speaker goes on
            listener = "host" if speaker != "host" else str(rng.choice(roles[1:]))
            bc = talkers[listener].backchannel(rng)
            more = talkers[speaker].turn(rng.uniform(1.5, 5.0))
            if bc is not None and more is not None:
                pieces.append((listener, bc, rng.uniform(0.2, 0.5)))
                pieces.append((speaker, more, rng.uniform(0.2, 0.5)))
        others = [r for r in roles if r != speaker and talkers[r].left() > 0] or ["host"]
        # Two guests: mostly through the host, sometimes guest to guest.
        speaker = others[0] if len(others) == 1 or rng.random() < 0.5 else others[1]
        if condition == "two_guests" and speaker == "host" and rng.random() < 0.35:
            speaker = "guest2" if pieces[-1][0] == "guest" else "guest"
    if condition == "overlap":
        changes = [k for k in range(1, len(pieces)) if pieces[k][0] != pieces[k - 1][0]
                   and len(pieces[k - 1][1]) > 1.5 * SR and len(pieces[k][1]) > 1.5 * SR]
        for k in rng.choice(changes, size=min(len(changes), int(rng.integers(3, 5))),
                            replace=False):
            role, wav, _ = pieces[k]
            pieces[k] = (role, wav, -rng.uniform(0.3, 0.5))
    third_pool = [p for p in voices.pool if p[0] not in LONG_SEX]
    if condition == "third":
        spk, sex, utt = third_pool[(7 * index) % len(third_pool)]
        units = [utt[a:b] for a, b in phrases(utt, 0.2)]
        turns, cur = [], []
        for u in units:  # 2-7 s turns of the third voice out of its phrases
            cur.append(u)
            if sum(len(x) for x in cur) >= rng.uniform(2.0, 4.0) * SR:
                turns.append(np.concatenate(cur)[: int(7 * SR)])
                cur = []
        if cur and sum(len(x) for x in cur) >= 1.5 * SR:
            turns.append(np.concatenate(cur))
        turns = turns[:4]
        slots = sorted(rng.choice(np.arange(2, len(pieces)), size=len(turns), replace=False))
        for offset, (slot, wav) in enumerate(zip(slots, turns, strict=True)):
            pieces.insert(slot + offset, ("other", wav, rng.uniform(0.2, 0.6)))
        sexes += sex
    if condition == "events":
        pieces = add_events(pieces, host_utts, rng)
    audio, truth = _place(pieces)
    events = [item for item in truth if item[2] in EVENT_KINDS]
    truth = [item for item in truth if item[2] not in EVENT_KINDS]
    if condition == "events":
        audio = add_music_bed(audio, truth, rng)
    if "babble" in condition:
        audio = add_babble(audio, truth, third_pool, float(condition.split("babble")[1]), rng,
                           CROWD[0])
    if condition == "enroll3s":
        enrollment = enrollment[: 3 * SR]
    if condition.startswith("absent"):
        # Enrolled with someone who never speaks here (one of the 40).
        enrollment = third_pool[(11 * index + 3) % len(third_pool)][2][: 10 * SR]
    return Dialogue(f"{condition}-{index:02d}", audio, enrollment, truth,
                    guests=2 if condition == "two_guests" else 1,
                    main_roles=tuple(roles), sexes=sexes, events=events)


def add_events(pieces: list, reference: list[np.ndarray], rng: np.random.Generator) -> list:
    """6-9 laughter / applause / music pieces between turns, at -6..+3 dB of the speech."""
    from tasks.sources.synth_show import sounds

    rms = float(np.sqrt(np.mean(np.concatenate(reference) ** 2)))
    slots = sorted(rng.choice(np.arange(2, len(pieces)), size=int(rng.integers(6, 10)),
                              replace=False))
    for offset, slot in enumerate(slots):
        kind = str(rng.choice(EVENT_KINDS, p=[0.45, 0.35, 0.2]))
        wav = sounds.make_event(kind, float(rng.uniform(1.0, 4.0)), SR, rng).astype(np.float64)
        wav *= rms * 10 ** (rng.uniform(-6, 3) / 20) / (np.sqrt(np.mean(wav ** 2)) + 1e-9)
        pieces.insert(slot + offset, (kind, wav.astype(np.float32), rng.uniform(0.2, 0.6)))
    return pieces


def add_music_bed(audio: np.ndarray, truth, rng: np.random.Generator) -> np.ndarray:
    """A music bed 15 dB under the speech for the first 30 s (an opening under the talk)."""
    from tasks.sources.synth_show import sounds

    n = min(len(audio), 30 * SR)
    bed = sounds.music(n / SR, SR, rng)
    reference = sounds.speech_rms(audio, [(a, b) for a, b, _ in truth], SR)
    mixed, _ = sounds.add_at(audio.astype(np.float64), bed, 0.0, -15.0, reference, SR)
    return (mixed / max(1.0, np.abs(mixed).max())).astype(np.float32)


CROWD = [16]  # voices in the babble (--crowd)


def build_sexes(index: int, condition: str) -> str:
    """The sexes of a dialogue's main voices (host, guest[, guest2]), as `build_dialogue`."""
    host_id, guest_id = PAIRS[index % len(PAIRS)]
    sexes = LONG_SEX[host_id] + LONG_SEX[guest_id]
    if condition == "two_guests":
        sexes += next(LONG_SEX[s] for s in LONG_SEX if s not in (host_id, guest_id))
    return sexes


def add_babble(audio: np.ndarray, truth, pool, snr_db: float,
               rng: np.random.Generator, voices: int = 16) -> np.ndarray:
    """A crowd of `voices` voices (each looped from a random offset) + pink-ish noise, at
    `snr_db` below the dialogue's speech."""
    crowd = np.zeros_like(audio)
    for k in rng.choice(len(pool), size=min(voices, len(pool)), replace=False):
        utt = pool[k][2]
        reps = int(np.ceil(len(audio) / len(utt))) + 1
        loop = np.roll(np.tile(utt, reps), -int(rng.integers(len(utt))))[: len(audio)]
        crowd += loop / (np.std(utt) + 1e-9)
    white = rng.standard_normal(len(audio))
    pink = np.cumsum(white) - np.convolve(np.cumsum(white), np.ones(64) / 64, mode="same")
    noise = crowd / np.std(crowd) + 0.7 * pink / np.std(pink)
    speech = np.concatenate([audio[int(a * SR):int(b * SR)] for a, b, _ in truth])
    gain = np.sqrt(np.mean(speech ** 2) / np.mean(noise ** 2)) * 10 ** (-snr_db / 20)
    mixed = audio + gain * noise
    return (mixed / max(1.0, np.abs(mixed).max())).astype(np.float32)


# --------------------------------------------------------------------------------------------
# Systems


class CachedVAD:
    """The VAD's probabilities of a signal computed once per dialogue, for both systems."""

    def __init__(self, vad) -> None:
        self.vad, self.frame_s, self.cache = vad, vad.frame_s, {}

    def speech_probability(self, wav: np.ndarray) -> np.ndarray:
        key = (len(wav), hash(wav[:: max(1, len(wav) // 4096)].tobytes()))
        if key not in self.cache:
            self.cache[key] = self.vad.speech_probability(wav)
        return self.cache[key]


def baseline_turns(wav: np.ndarray, enrollment: np.ndarray, models, config) -> list:
    """resemblyzer 1.6 s windows + agglomerative clustering into two (the simple baseline)."""
    from sklearn.cluster import AgglomerativeClustering

    from tasks.audio.speakers import Turn, speech_regions, window_spans

    regions = speech_regions(models.vad.speech_probability(wav), models.vad.frame_s,
                             config.vad_threshold)
    spans = window_spans(regions, 1.6, 0.4)
    emb = models.embedder.embed_windows(wav, np.round(spans * SR).astype(int))
    e_regions = speech_regions(models.vad.speech_probability(enrollment), models.vad.frame_s,
                               config.vad_threshold)
    e_spans = window_spans(e_regions, 1.6, 0.4)
    enroll = models.embedder.embed_windows(enrollment, np.round(e_spans * SR).astype(int))
    enroll = enroll.mean(axis=0)
    labels = AgglomerativeClustering(n_clusters=2, metric="cosine",
                                     linkage="average").fit_predict(emb)
    sims = [emb[labels == k].mean(axis=0) @ enroll if np.any(labels == k) else -1 for k in (0, 1)]
    host = int(np.argmax(sims))
    centres = spans.mean(axis=1)
    step = 0.05
    turns: list = []
    for a, b in regions:
        times = np.arange(a, b, step) + step / 2
        nearest = np.abs(centres[None, :] - times[:, None]).argmin(axis=1)
        names = np.where(labels[nearest] == host, "host", "guest")
        start = 0
        for i in range(1, len(times) + 1):
            if i == len(times) or names[i] != names[start]:
                lo = a if start == 0 else times[start] - step / 2
                hi = b if i == len(times) else times[i] - step / 2
                turns.append(Turn(float(lo), float(hi), str(names[start]), 1.0))
                start = i
    # Like the project's turns, consecutive turns meet in the middle of the pause between
    # them (a pause inside one speaker's turn is that speaker's), so neither system loses the
    # frames of short pauses the reference counts as speech.
    merged: list = []
    for t in turns:
        if merged and merged[-1].speaker == t.speaker:
            merged[-1] = Turn(merged[-1].start_s, t.end_s, t.speaker, 1.0)
        else:
            merged.append(t)
    return [Turn((merged[k - 1].end_s + t.start_s) / 2 if k else t.start_s,
                 (t.end_s + merged[k + 1].start_s) / 2 if k + 1 < len(merged) else t.end_s,
                 t.speaker, 1.0) for k, t in enumerate(merged)]


def project_turns(wav: np.ndarray, enrollment: np.ndarray, models, config, guests: int):
    """gesturebot's segmentation: (turns, video verdict or None)."""
    from tasks.audio import speakers

    result = speakers.segment_signal(wav, speakers.embed_enrollment(enrollment, models, config),
                                     models, config, guests=guests, enrollment_wav=enrollment)
    EVIDENCE.append(np.nan if result.evidence is None else result.evidence.relative)
    return list(result.turns), "|".join(result.verdicts) or "ok"


EVIDENCE: list[float] = []  # per project run: where the enrollment lies (host_evidence)


# --------------------------------------------------------------------------------------------
# Scoring


def _frames(turns, truth, end_s: float, step: float = 0.01):
    """Per 10 ms: the reference role, how many voices speak, the predicted speaker."""
    times = np.arange(0, end_s, step) + step / 2
    ref = np.full(len(times), "", dtype=object)
    count = np.zeros(len(times), dtype=int)
    for a, b, role in truth:
        inside = (times >= a) & (times < b)
        ref[inside] = role
        count[inside] += 1
    guess = np.full(len(times), "none", dtype=object)
    for t in turns:
        guess[(times >= t.start_s) & (times < t.end_s)] = t.speaker
    return times, ref, count, guess


def _changes(items) -> list[tuple[float, str, str]]:
    """(time, from, to) changes of speaker between consecutive (start, end, role) items."""
    out = []
    for prev, nxt in zip(items[:-1], items[1:], strict=True):
        if prev[2] != nxt[2]:
            out.append(((prev[1] + nxt[0]) / 2, prev[2], nxt[2]))
    return out


def _f1(predicted: list[float], expected: list[float]) -> float:
    return _f1_spans(predicted, [(e, e) for e in expected])


def _gaps(items) -> list[tuple[float, float]]:
    """The pause (lo, hi) at each change of speaker of `_changes(items)`: from the end of one
    turn to the start of the next (hi < lo where the next starts early)."""
    return [(min(prev[1], nxt[0]), max(prev[1], nxt[0]))
            for prev, nxt in zip(items[:-1], items[1:], strict=True) if prev[2] != nxt[2]]


def _f1_spans(predicted: list[float], expected: list[tuple[float, float]]) -> float:
    """F1 of predicted change instants against expected changes, each a span (lo, hi): a
    prediction within TOLERANCE_S of the span matches (a point span: +-TOLERANCE_S)."""
    def distance(p: float, span: tuple[float, float]) -> float:
        return max(span[0] - p, 0.0, p - span[1])

    pairs = sorted((distance(p, e), i, j) for i, p in enumerate(predicted)
                   for j, e in enumerate(expected) if distance(p, e) <= TOLERANCE_S)
    used_p, used_e = set(), set()
    for _, i, j in pairs:
        if i not in used_p and j not in used_e:
            used_p.add(i)
            used_e.add(j)
    if not predicted and not expected:
        return 1.0
    p = len(used_p) / len(predicted) if predicted else 0.0
    r = len(used_e) / len(expected) if expected else 0.0
    return 2 * p * r / (p + r) if p + r else 0.0


GUEST_NAMES = ("guest", "guest2", "guest3")


def score(turns, dialogue: Dialogue) -> dict[str, float]:
    end = max([b for _, b, _ in dialogue.truth + dialogue.events] + [t.end_s for t in turns]
              + [0.0])
    times, ref, count, guess = _frames(turns, dialogue.truth, end)
    single = count == 1
    # Guests are interchangeable: score the naming of the predicted guests that fits best.
    predicted_guests = sorted({g for g in guess[single] if str(g).startswith("guest")})
    truth_guests = [r for r in dialogue.main_roles if r != "host"]
    best_acc, best_map = -1.0, {}
    from itertools import permutations

    options = predicted_guests + ["?"] * len(truth_guests)
    for perm in set(permutations(options, len(truth_guests))):
        mapping = dict(zip(truth_guests, perm, strict=True))
        mapped = np.array([mapping.get(r, r) for r in ref[single]], dtype=object)
        acc = float(np.mean(guess[single] == mapped))
        if acc > best_acc:
            best_acc, best_map = acc, mapping
    out: dict[str, float] = {"label_accuracy": best_acc}
    if len(truth_guests) >= 2:
        # Strict: the stage's naming rule applied to the truth (guests by speech time, the
        # most speech `guest`), names compared as they are.
        seconds = {r: sum(b - a for a, b, role in dialogue.truth if role == r)
                   for r in truth_guests}
        named = {r: GUEST_NAMES[k] for k, r in enumerate(sorted(truth_guests,
                                                                 key=lambda r: -seconds[r]))}
        mapped = np.array([named.get(r, r) for r in ref[single]], dtype=object)
        out["label_accuracy_strict"] = float(np.mean(guess[single] == mapped))
    # Boundaries: changes between main roles, as the reference marks them (`other` excluded
    # from the main sequence; a change around a third voice counts at its edges).
    truth_items = sorted(dialogue.truth)
    # A stretch cut out as non-speech (laughter, applause) is no one's turn: not a change.
    pred_items = [(t.start_s, t.end_s, t.speaker) for t in turns
                  if getattr(t, "reason", None) != "non-speech"]
    out["boundary_f1"] = _f1([c[0] for c in _changes(pred_items)],
                             [c[0] for c in _changes(truth_items)])
    if dialogue.events:
        # A change across a sound (laughter between two turns): any cut in the pause around
        # it is right; the point F1 above asks for the pause's middle.
        out["boundary_f1_in_pause"] = _f1_spans([c[0] for c in _changes(pred_items)],
                                                _gaps(truth_items))
    main = single & np.isin(ref, list(dialogue.main_roles))
    roles_pred = guess[main]
    share = max((np.mean(roles_pred == r) for r in set(roles_pred)), default=1.0)
    truth_share = [np.mean(ref[main] == r) for r in dialogue.main_roles]
    out["collapsed"] = float(share >= 0.97 and sum(s >= 0.15 for s in truth_share) >= 2)
    other = single & (ref == "other")
    if other.any():
        out["other_recall"] = float(np.mean(guess[other] == "other"))
    out["main_marked_other"] = float(np.mean(guess[main] == "other")) if main.any() else 0.0
    kept = np.zeros(len(times), dtype=bool)  # inside a clip the stage would keep
    for t in turns:
        if t.speaker not in ("other", "none") and getattr(t, "reason", None) is None:
            kept |= (times >= t.start_s) & (times < t.end_s)
    both = count >= 2
    if both.any():
        out["overlap_in_kept"] = float(np.mean(kept[both]))
        out["single_dropped_as_overlap"] = float(np.mean(~kept[main] & (guess[main] != "other")))
    if dialogue.events:
        sound = np.zeros(len(times), dtype=bool)
        for a, b, _ in dialogue.events:
            sound |= (times >= a) & (times < b)
        sound &= count == 0
        out["events_in_kept"] = float(np.mean(kept[sound])) if sound.any() else 0.0
        out["main_not_kept"] = float(np.mean(~kept[main])) if main.any() else 0.0
    if dialogue.guests >= 2:
        tg = [(c[0]) for c in _changes(truth_items) if c[1].startswith("guest")
              and c[2].startswith("guest")]
        pg = [(c[0]) for c in _changes(pred_items) if c[1].startswith("guest")
              and c[2].startswith("guest")]
        out["guest_change_f1"] = _f1(pg, tg)
    # Per clip (host/guest turns): correctness = share of its single-speaker frames right.
    clips = []
    inverse = {v: k for k, v in best_map.items()}
    for t in turns:
        if t.speaker == "other" or t.speaker == "none":
            continue
        inside = single & (times >= t.start_s) & (times < t.end_s)
        if inside.sum() < 10:
            continue
        right = np.mean(np.array([inverse.get(t.speaker, t.speaker)] * int(inside.sum()),
                                 dtype=object) == ref[inside])
        clips.append((t.confidence, float(right), t.end_s - t.start_s))
    out["_clips"] = clips  # type: ignore[assignment]
    return out


CONFIDENCE_BINS = (0.0, 0.5, 0.7, 0.8, 0.9, 0.95, 1.0001)


def calibration(clips: list[tuple[float, float, float]]) -> dict[str, float | str]:
    """Does the per-clip confidence predict errors? ECE over 10 equal bins (clip-weighted),
    clip accuracy per confidence bin (`CONFIDENCE_BINS`, with the clip count), the accuracy of
    the least confident fifth against the rest, and the share of wrong clips (accuracy < 0.5)
    found among the least confident fifth."""
    if len(clips) < 5:
        return {}
    conf = np.array([c for c, _, _ in clips])
    right = np.array([r for _, r, _ in clips])
    bins = np.clip((conf * 10).astype(int), 0, 9)
    ece = sum(abs(conf[bins == b].mean() - right[bins == b].mean()) * np.mean(bins == b)
              for b in range(10) if np.any(bins == b))
    low = conf <= np.quantile(conf, 0.2)
    wrong = right < 0.5
    out: dict[str, float | str] = {
        "confidence_ece": float(ece), "low_conf_clip_accuracy": float(right[low].mean()),
        "other_clip_accuracy": float(right[~low].mean()) if (~low).any() else 1.0,
        "mean_confidence": float(conf.mean()), "mean_clip_accuracy": float(right.mean()),
        "clips": float(len(clips)), "wrong_clips": float(wrong.sum()),
        "wrong_clips_in_low_conf_fifth": float(wrong[low].sum() / wrong.sum())
        if wrong.any() else 1.0}
    cells = []
    for lo, hi in zip(CONFIDENCE_BINS[:-1], CONFIDENCE_BINS[1:], strict=True):
        inside = (conf >= lo) & (conf < hi)
        if inside.any():
            cells.append(f"{lo:.2f}-{min(hi, 1):.2f}:{right[inside].mean():.3f}"
                         f"/n{int(inside.sum())}")
    out["accuracy_by_confidence"] = ",".join(cells)
    return out


def _print_calibration(prefix: str, clips: list[tuple[float, float, float]]) -> None:
    for key, value in calibration(clips).items():
        shown = value if isinstance(value, str) else (
            f"{int(value)}" if key in ("clips", "wrong_clips") else f"{value:.3f}")
        print(f"RESULT {prefix}_{key}={shown}")


# --------------------------------------------------------------------------------------------


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dialogues", type=int, default=20)
    parser.add_argument("--conditions", default=",".join(CONDITIONS))
    parser.add_argument("--no-baseline", action="store_true")
    parser.add_argument("--crowd", type=int, default=16, help="voices in the babble")
    parser.add_argument("--verbose", action="store_true")
    parser.add_argument("--embedder", default="resemblyzer",
                        help="the project's embedder (SegmentationConfig.embedder); the "
                             "baseline always uses resemblyzer")
    args = parser.parse_args()
    CROWD[0] = args.crowd
    if not (FIXTURES / "librispeech" / "long").is_dir():
        print(f"fixtures {FIXTURES / 'librispeech'} not found: clone the project beside "
              "../shared", file=sys.stderr)
        return 1
    import torch

    from tasks.audio.speakers import EMBEDDERS, SegmentationConfig, SpeakerModels

    torch.set_num_threads(1)
    config = SegmentationConfig(embedder=args.embedder)
    loaded = SpeakerModels.load(args.embedder)
    vad = CachedVAD(loaded.vad)
    models = SpeakerModels(vad=vad, embedder=loaded.embedder)
    baseline_models = (models if args.embedder == "resemblyzer" else
                       SpeakerModels(vad=vad, embedder=EMBEDDERS["resemblyzer"]()))
    print(f"# project embedder: {args.embedder}")
    voices = load_voices()
    pooled: list[tuple[float, float, float]] = []
    for condition in args.conditions.split(","):
        if condition not in CONDITIONS:
            print(f"unknown condition {condition!r}; known: {CONDITIONS}", file=sys.stderr)
            return 2
        systems = ["project"] + ([] if args.no_baseline else ["baseline"])
        rows: dict[str, list[dict]] = {s: [] for s in systems}
        cpu = dict.fromkeys(systems, 0.0)
        audio_s = 0.0
        verdicts: dict[str, int] = {}
        EVIDENCE.clear()
        for index in range(args.dialogues):
            d = build_dialogue(voices, index, condition)
            audio_s += len(d.audio) / SR
            # The VAD is the same model on the same audio for both systems: run once, its CPU
            # time charged to each.
            vad.cache.clear()
            # Each dialogue pays for its enrollment, as the baseline does (a build embeds a
            # show's one enrollment once: SpeakerModels.enrollments).
            models.enrollments.clear()
            started = time.process_time()
            vad.speech_probability(d.audio)
            vad.speech_probability(d.enrollment)
            vad_cpu = time.process_time() - started
            for system in systems:
                cpu[system] += vad_cpu
                started = time.process_time()
                if system == "project":
                    turns, verdict = project_turns(d.audio, d.enrollment, models, config,
                                                   d.guests)
                    verdicts[str(verdict)] = verdicts.get(str(verdict), 0) + 1
                else:
                    turns = baseline_turns(d.audio, d.enrollment, baseline_models, config)
                cpu[system] += time.process_time() - started
                s = score(turns, d)
                rows[system].append(s)
                if args.verbose:
                    extra = (f"verdict={verdict} evidence={EVIDENCE[-1]:.3f} "
                             if system == "project" else "")
                    print(f"# {d.name} {d.sexes} {len(d.audio) / SR:5.0f}s {system:8s} {extra}"
                          + " ".join(f"{k}={v:.3f}" for k, v in s.items()
                                     if not k.startswith("_")), flush=True)
        print(f"# {condition}: {args.dialogues} dialogues, {audio_s / 60:.1f} min of audio")
        sexes = [build_sexes(index, condition) for index in range(args.dialogues)]
        for system in systems:
            keys = list(dict.fromkeys(k for r in rows[system] for k in r
                                      if not k.startswith("_")))
            for key in keys:
                values = [r[key] for r in rows[system] if key in r]
                if key == "collapsed":
                    print(f"RESULT {condition}_{system}_collapsed={int(sum(values))} "
                          f"of {len(values)}")
                else:
                    print(f"RESULT {condition}_{system}_{key}={np.mean(values):.3f} "
                          f"(min {np.min(values):.3f})")
            for kind, same in (("same_sex", True), ("mixed_sex", False)):
                values = [r["label_accuracy"] for r, sx in zip(rows[system], sexes, strict=True)
                          if (len(set(sx)) == 1) == same]
                if values:
                    print(f"RESULT {condition}_{system}_label_accuracy_{kind}="
                          f"{np.mean(values):.3f} (n {len(values)})")
            print(f"RESULT {condition}_{system}_cpu_x_realtime_per_core="
                  f"{audio_s / cpu[system]:.1f} x")
        clips = [c for r in rows["project"] for c in r["_clips"]]
        _print_calibration(f"{condition}_project", clips)
        if not condition.startswith("absent"):  # an absent host's clips: dropped by the verdict
            pooled += clips
        measured = [e for e in EVIDENCE if np.isfinite(e)]
        if measured:
            print(f"RESULT {condition}_project_host_evidence={np.median(measured):.3f} (min "
                  f"{np.min(measured):.3f}, max {np.max(measured):.3f}, measured on "
                  f"{len(measured)} of {len(EVIDENCE)})")
        print(f"RESULT {condition}_project_verdicts="
              + ",".join(f"{k}:{v}" for k, v in sorted(verdicts.items())), flush=True)
    if pooled:
        print("# calibration pooled over the conditions run (absent host excluded)")
        _print_calibration("all_project", pooled)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    raise SystemExit(main())
