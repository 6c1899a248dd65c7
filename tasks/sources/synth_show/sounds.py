"""Broadcast sounds of a talk-show studio, made from numbers: applause, laughter, music, murmur.

Real talk shows carry more than the two voices (paper IV-A: the speaker stage must cut at every
change of speaker in them): the audience laughs and applauds, a band plays stings between
segments and a music bed under the opening, the audience murmurs. These generators make such
sounds from a seeded random stream, so an episode with broadcast sound is reproducible and its
truth (which sound, where) is exact. They are procedural, not recordings: acoustically they
have what matters to a voice-activity detector and a speaker embedder (applause is broadband
bursts, laughter is voiced, pitched and rhythmic like speech, music is harmonic and steady).

Every generator returns float32 mono at `sr`, peak-normalised to 1 unless said otherwise; the
mixer (`mix_broadcast`) sets the levels.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

KINDS = ("laughter", "applause", "music")


def _resonator(signal: np.ndarray, freq: float, bandwidth: float, sr: int) -> np.ndarray:
    """A two-pole resonance at `freq` (Hz) with `bandwidth` (Hz): a formant or a clap's body."""
    from scipy.signal import lfilter

    r = np.exp(-np.pi * bandwidth / sr)
    theta = 2 * np.pi * freq / sr
    return lfilter([1 - r], [1, -2 * r * np.cos(theta), r * r], signal)


def _normalised(x: np.ndarray) -> np.ndarray:
    peak = float(np.max(np.abs(x))) if len(x) else 0.0
    return (x / peak if peak > 0 else x).astype(np.float32)


def _envelope(n: int, sr: int, attack_s: float, release_s: float) -> np.ndarray:
    env = np.ones(n)
    a, r = min(int(attack_s * sr), n // 2), min(int(release_s * sr), n // 2)
    if a:
        env[:a] = np.linspace(0, 1, a)
    if r:
        env[n - r:] *= np.linspace(1, 0, r) ** 2
    return env


def applause(duration_s: float, sr: int, rng: np.random.Generator,
             clappers: int = 40) -> np.ndarray:
    """An audience clapping: each clapper's claps (short resonant noise bursts) at their own
    rate of 3-6 per second with jitter, swelling in and dying out."""
    n = int(duration_s * sr)
    out = np.zeros(n)
    for _ in range(clappers):
        rate = rng.uniform(3.0, 6.0)
        times = np.cumsum(rng.normal(1 / rate, 0.12 / rate, size=int(duration_s * rate) + 4))
        times = times[times < duration_s] + rng.uniform(0, 0.3)
        train = np.zeros(n)
        idx = (times[times < duration_s] * sr).astype(int)
        train[idx] = rng.uniform(0.5, 1.0, size=len(idx))
        length = int(0.012 * sr)
        burst = rng.standard_normal(length) * np.exp(-np.arange(length) / (0.0025 * sr))
        body = _resonator(burst, rng.uniform(900, 2500), rng.uniform(300, 900), sr)
        out += np.convolve(train, body)[:n]
    return _normalised(out * _envelope(n, sr, 0.25, min(1.0, duration_s / 3)))


def laughter(duration_s: float, sr: int, rng: np.random.Generator,
             laughers: int = 12) -> np.ndarray:
    """An audience laughing: each laugher's bout of voiced "ha" syllables (4-6 per second,
    pitch 180-420 Hz falling through each syllable, through an open-vowel's formants, breathy),
    louder at the start and fading."""
    n = int(duration_s * sr)
    out = np.zeros(n)
    for _ in range(laughers):
        f0 = rng.uniform(180, 420)
        rate = rng.uniform(4.0, 6.0)
        bout = rng.uniform(0.5, 1.0) * duration_s
        start = rng.uniform(0, 0.25 * duration_s)
        voice = np.zeros(n)
        t = start
        while t < min(start + bout, duration_s - 0.15):
            length = int(rng.uniform(0.08, 0.14) * sr)
            first = int(t * sr)
            if first + length >= n:
                break
            pitch = f0 * np.linspace(1.1, 0.85, length) * (1 + 0.02 * rng.standard_normal())
            phase = 2 * np.pi * np.cumsum(pitch) / sr
            # A glottal pulse train: a sawtooth's harmonics, then the vowel's formants.
            source = sum(np.sin(k * phase) / k for k in range(1, 12))
            source = source + 0.3 * rng.standard_normal(length)  # breath
            syllable = source * np.hanning(length) * (1 - 0.6 * (t - start) / max(bout, 1e-3))
            voice[first:first + length] += syllable
            t += 1 / rate * rng.uniform(0.85, 1.15)
        for freq, bw in ((rng.uniform(650, 900), 120), (rng.uniform(1100, 1500), 160),
                         (rng.uniform(2400, 2800), 250)):
            out += _resonator(voice, freq, bw, sr)
    return _normalised(out * _envelope(n, sr, 0.05, min(0.8, duration_s / 3)))


def music(duration_s: float, sr: int, rng: np.random.Generator) -> np.ndarray:
    """A band's sting or bed: a four-chord progression of harmonic tones, a bass line, a kick
    drum on the beat and a hi-hat between, at 96-132 beats per minute."""
    n = int(duration_s * sr)
    t = np.arange(n) / sr
    beat = 60.0 / rng.uniform(96, 132)
    root = 110.0 * 2 ** (rng.integers(0, 12) / 12)
    progression = [(0, 4, 7), (7, 11, 14), (9, 12, 16), (5, 9, 12)]  # I V vi IV
    out = np.zeros(n)
    bar = 4 * beat
    for k in range(int(np.ceil(duration_s / bar))):
        lo, hi = int(k * bar * sr), min(int((k + 1) * bar * sr), n)
        if lo >= n:
            break
        chord = progression[k % 4]
        seg = t[lo:hi] - t[lo]
        env = np.exp(-seg / (1.5 * bar)) * _envelope(hi - lo, sr, 0.02, 0.05)
        for semitone in chord:
            f = 2 * root * 2 ** (semitone / 12)
            out[lo:hi] += env * sum(np.sin(2 * np.pi * h * f * seg) / h ** 1.5
                                    for h in range(1, 6))
        f_bass = root * 2 ** (chord[0] / 12) / 2
        out[lo:hi] += 1.5 * env * np.sin(2 * np.pi * f_bass * seg)
    kick_len = int(0.12 * sr)
    kt = np.arange(kick_len) / sr
    kick = np.sin(2 * np.pi * np.cumsum(50 + 90 * np.exp(-kt / 0.03)) / sr) * np.exp(-kt / 0.05)
    hat_len = int(0.03 * sr)
    hat = rng.standard_normal(hat_len) * np.exp(-np.arange(hat_len) / (0.006 * sr))
    for k in range(int(duration_s / beat) + 1):
        first = int(k * beat * sr)
        if first + kick_len < n:
            out[first:first + kick_len] += 3.0 * kick
        half = int((k + 0.5) * beat * sr)
        if half + hat_len < n:
            out[half:half + hat_len] += 0.8 * hat
    return _normalised(out * _envelope(n, sr, 0.05, min(1.0, duration_s / 4)))


def murmur(voices: Sequence[np.ndarray], n: int, rng: np.random.Generator) -> np.ndarray:
    """An audience murmuring: the given utterances of many other people, each looped from a
    random offset, all at once (equal loudness), unit RMS."""
    crowd = np.zeros(n)
    for utt in voices:
        if len(utt) == 0:
            continue
        reps = int(np.ceil(n / len(utt))) + 1
        loop = np.roll(np.tile(utt, reps), -int(rng.integers(len(utt))))[:n]
        crowd += loop / (np.std(utt) + 1e-9)
    return (crowd / (np.std(crowd) + 1e-9)).astype(np.float32)


@dataclass(frozen=True)
class Sound:
    """One broadcast sound of an episode's truth: which kind, where (s), how loud (dB
    relative to the episode's speech, RMS over the sound's span)."""

    kind: str  # laughter | applause | music | murmur | music_bed
    start_s: float
    end_s: float
    level_db: float


def make_event(kind: str, duration_s: float, sr: int, rng: np.random.Generator) -> np.ndarray:
    """One event of `kind` (laughter, applause or music), peak-normalised."""
    if kind == "laughter":
        return laughter(duration_s, sr, rng)
    if kind == "applause":
        return applause(duration_s, sr, rng)
    if kind == "music":
        return music(duration_s, sr, rng)
    raise ValueError(f"unknown broadcast sound {kind!r}; known: {KINDS}")


def speech_rms(audio: np.ndarray, spans_s: Sequence[tuple[float, float]], sr: int) -> float:
    """RMS of `audio` over the speech spans (the reference every level is relative to)."""
    parts = [audio[int(a * sr):int(b * sr)] for a, b in spans_s]
    speech = np.concatenate(parts) if parts else audio
    return float(np.sqrt(np.mean(speech.astype(np.float64) ** 2))) or 1e-9


def add_at(audio: np.ndarray, sound: np.ndarray, start_s: float, level_db: float,
           reference_rms: float, sr: int) -> tuple[np.ndarray, float]:
    """`sound` added at `start_s` with its RMS `level_db` relative to `reference_rms`; returns
    (audio, end_s) (the sound is cut at the end of `audio`)."""
    first = int(start_s * sr)
    piece = sound[: max(0, len(audio) - first)].astype(np.float64)
    rms = float(np.sqrt(np.mean(piece ** 2))) if len(piece) else 0.0
    if rms > 0:
        audio[first:first + len(piece)] += piece * reference_rms * 10 ** (level_db / 20) / rms
    return audio, (first + len(piece)) / sr


# Other people in the audience, for the murmur (espeak-ng voice variants besides the two
# main voices).
MURMUR_VOICES = ("en+m1", "en+m2", "en+m4", "en+m7", "en+f1", "en+f2", "en+f4", "en-us+m5")
REACTION_KINDS = (("laughter", 0.45), ("applause", 0.35), ("music", 0.20))


class EpisodeSound:
    """One episode's broadcast sound (`SynthShowConfig`'s sound options).

    While the turns are laid out, `gap_after` decides, turn by turn, whether the audience
    reacts (laughter, applause, a band sting: the next turn waits for it) or the next speaker
    starts early (cross-talk); `mix` then adds the reactions, the music bed and the audience's
    murmur to the speech and returns the truth of every sound. All draws come from the
    episode's own sound stream, so the dialogue of an episode does not depend on its sound.
    """

    def __init__(self, config, rng: np.random.Generator) -> None:
        self.config, self.rng = config, rng
        self.reactions: list[tuple[str, float, float, float]] = []  # kind, start, s, dB

    def gap_after(self, end_s: float, turn_s: float, gap_s: float) -> float:
        """The time from the end of a turn (at `end_s`, `turn_s` long) to the next turn's
        start: `gap_s`, or room for a reaction, or negative (cross-talk)."""
        c, rng = self.config, self.rng
        p_reaction = min(1.0, c.reactions_per_min * (turn_s + gap_s) / 60.0)
        if c.reactions_per_min > 0 and rng.random() < p_reaction:
            kinds, weights = zip(*REACTION_KINDS, strict=True)
            kind = str(rng.choice(kinds, p=weights))
            start = end_s + float(rng.uniform(0.1, 0.3))
            seconds = float(rng.uniform(1.0, 4.0))
            self.reactions.append((kind, start, seconds, float(rng.uniform(-6.0, 3.0))))
            return start - end_s + seconds + float(rng.uniform(0.2, 0.5))
        if c.cross_talk > 0 and rng.random() < c.cross_talk:
            return -float(rng.uniform(0.3, 0.6))
        return gap_s

    def mix(self, speech: np.ndarray, spans_s: Sequence[tuple[float, float]], sr: int,
            say) -> tuple[np.ndarray, tuple[Sound, ...]]:
        """(speech + every sound, float32 within [-1, 1]; the sounds' truth, in time order).

        `say(text, voice, rate_wpm, pitch) -> samples` speaks the murmur's sentences.
        """
        from tasks.sources.synth_show import dialogue

        c, rng = self.config, self.rng
        reference = speech_rms(speech, spans_s, sr)
        out = speech.astype(np.float64).copy()
        truth: list[Sound] = []
        for kind, start, seconds, level in self.reactions:
            out, end = add_at(out, make_event(kind, seconds, sr, rng), start, level, reference,
                              sr)
            truth.append(Sound(kind, round(start, 3), round(end, 3), level))
        duration = len(out) / sr
        if c.music_snr_db is not None:
            out, _ = add_at(out, music(duration, sr, rng), 0.0, -c.music_snr_db, reference, sr)
            truth.append(Sound("music_bed", 0.0, round(duration, 3), -c.music_snr_db))
        if c.audience_snr_db is not None:
            people = []
            for voice in MURMUR_VOICES:
                plans = dialogue.plan_turns(3, rng, max_sentences=2)
                text = " ".join(s for plan in plans for s in plan.sentences)
                people.append(np.asarray(say(text, voice, int(rng.integers(120, 170)),
                                             int(rng.integers(30, 70))), dtype=np.float64))
            out, _ = add_at(out, murmur(people, len(out), rng), 0.0, -c.audience_snr_db,
                            reference, sr)
            truth.append(Sound("murmur", 0.0, round(duration, 3), -c.audience_snr_db))
        peak = float(np.max(np.abs(out))) if len(out) else 0.0
        if peak > 1.0:
            out /= peak
        return out.astype(np.float32), tuple(sorted(truth, key=lambda s: s.start_s))
