"""Speech (the Synth Show's voices, the avatar video's sound): espeak-ng through ctypes, with
each word's start and end time.

`espeakng-loader` ships libespeak-ng 1.52 and its voice data (docs/design.md). In retrieval mode
(`AUDIO_OUTPUT_RETRIEVAL`) espeak calls our callback synchronously with 16-bit samples and
events; WORD events carry the word's character position and its first sample. A word's end is
the last loud sample before the next word (or clause end) starts, so pauses between words are
real silences in the time line, which the gesture grammar uses for listener nods.

espeak-ng keeps global state: one `Speaker` per process (`speaker()`; a second
espeak_Initialize in one process hangs espeak-ng), calls serialised by a lock, and one
episode's script per fresh process (`fresh_process_context`; why: `ground_truth.generate_truth`).
"""

from __future__ import annotations

import ctypes
import multiprocessing
import multiprocessing.forkserver
import os
import threading
from dataclasses import dataclass

import espeakng_loader
import numpy as np

from storage_schemas.core.errors import ConfigError, InputError

_AUDIO_OUTPUT_RETRIEVAL = 1
_INITIALIZE_DONT_EXIT = 0x8000
_POS_CHARACTER = 1
_CHARS_AUTO = 0
_EVENT_LIST_TERMINATED = 0
_EVENT_WORD = 1
_EVENT_END = 5
_EVENT_MSG_TERMINATED = 6
_PARAM_RATE = 1
_PARAM_PITCH = 3

# A word's audible end: the envelope (10 ms RMS) drops below this fraction of full scale.
_SILENCE_RMS = 0.02
_ENVELOPE_S = 0.010


class _Event(ctypes.Structure):
    _fields_ = [
        ("type", ctypes.c_int),
        ("unique_identifier", ctypes.c_uint),
        ("text_position", ctypes.c_int),  # 1-based character position in the text
        ("length", ctypes.c_int),  # characters of the word
        ("audio_position", ctypes.c_int),  # milliseconds
        ("sample", ctypes.c_int),  # sample index of the event
        ("user_data", ctypes.c_void_p),
        ("id", ctypes.c_void_p),
    ]


_CALLBACK = ctypes.CFUNCTYPE(
    ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int, ctypes.POINTER(_Event)
)


@dataclass(frozen=True)
class SpokenWord:
    """One word of an utterance: its text span and its time (s, from the utterance start)."""

    text: str
    char_start: int
    start_s: float
    end_s: float


@dataclass(frozen=True)
class Utterance:
    """Synthesised speech: float32 mono samples in [-1, 1] and the words' timings."""

    samples: np.ndarray
    sample_rate: int
    words: tuple[SpokenWord, ...]

    @property
    def duration_s(self) -> float:
        return len(self.samples) / self.sample_rate


class Speaker:
    """The process-wide espeak-ng engine (use `speaker()`)."""

    _started_in: int | None = None  # pid of the process that initialised espeak-ng

    def __init__(self) -> None:
        if Speaker._started_in == os.getpid():
            # A second espeak_Initialize in one process hangs espeak-ng (measured:
            # espeak_SetVoiceByName never returns), so refuse instead of hanging.
            raise InputError("espeak-ng is already running in this process: use speaker()")
        Speaker._started_in = os.getpid()
        self._lib = ctypes.CDLL(espeakng_loader.get_library_path())
        self._lib.espeak_Initialize.restype = ctypes.c_int
        rate = self._lib.espeak_Initialize(
            _AUDIO_OUTPUT_RETRIEVAL, 0, espeakng_loader.get_data_path().encode(),
            _INITIALIZE_DONT_EXIT,
        )
        if rate <= 0:
            raise InputError(
                f"espeak-ng failed to initialise from {espeakng_loader.get_data_path()}: "
                "reinstall espeakng-loader (make setup)"
            )
        self.sample_rate = rate
        self._chunks: list[np.ndarray] = []
        self._events: list[tuple[int, int, int, int]] = []
        # Keep a reference: ctypes frees the trampoline when the Python object dies.
        self._callback = _CALLBACK(self._on_audio)
        self._lib.espeak_SetSynthCallback(self._callback)
        self._lock = threading.Lock()

    def _on_audio(self, wav, n_samples, events) -> int:  # noqa: ANN001 (ctypes pointers)
        if n_samples > 0:
            self._chunks.append(np.ctypeslib.as_array(wav, shape=(n_samples,)).copy())
        i = 0
        while events[i].type != _EVENT_LIST_TERMINATED:
            e = events[i]
            self._events.append((e.type, e.text_position, e.length, e.sample))
            i += 1
        return 0

    def say(self, text: str, voice: str, rate_wpm: int = 165, pitch: int = 50) -> Utterance:
        """Synthesise `text` (ASCII) with `voice`; word times come from espeak's events."""
        if not text.isascii():
            raise InputError(f"speech text must be ASCII, got {text!r}")
        with self._lock:
            if self._lib.espeak_SetVoiceByName(voice.encode()) != 0:
                raise ConfigError(
                    f"espeak-ng voice {voice!r} is not available; try 'en-us+m3' or 'en+f3' "
                    "(docs/design.md: 'en-gb' fails through this call)"
                )
            self._lib.espeak_SetParameter(_PARAM_RATE, int(rate_wpm), 0)
            self._lib.espeak_SetParameter(_PARAM_PITCH, int(pitch), 0)
            self._chunks.clear()
            self._events.clear()
            data = text.encode()
            # espeak-ng's noise sources draw from its own generator, seeded from the clock at
            # start-up: a fixed seed per call makes a fresh process reproducible.
            self._lib.espeak_ng_SetRandSeed(ctypes.c_long(0))
            status = self._lib.espeak_Synth(
                data, len(data) + 1, 0, _POS_CHARACTER, 0, _CHARS_AUTO, None, None
            )
            self._lib.espeak_Synchronize()
            if status != 0:
                raise InputError(f"espeak-ng could not synthesise {text!r} (status {status})")
            pcm = np.concatenate(self._chunks) if self._chunks else np.zeros(0, np.int16)
            events = list(self._events)
        samples = pcm.astype(np.float32) / 32768.0
        return Utterance(samples, self.sample_rate, _words(text, events, samples,
                                                           self.sample_rate))


def _envelope(samples: np.ndarray, sample_rate: int) -> tuple[np.ndarray, int]:
    hop = max(1, int(_ENVELOPE_S * sample_rate))
    n = len(samples) // hop
    frames = samples[: n * hop].reshape(n, hop)
    return np.sqrt((frames.astype(np.float64) ** 2).mean(axis=1)), hop


def _words(
    text: str, events: list[tuple[int, int, int, int]], samples: np.ndarray, sample_rate: int
) -> tuple[SpokenWord, ...]:
    """Word spans from WORD events; a word ends at its last loud sample before the next event."""
    rms, hop = _envelope(samples, sample_rate)
    starts = [(pos, length, sample) for kind, pos, length, sample in events
              if kind == _EVENT_WORD and length > 0]
    # Anything after a word that is not that word: the next word, a clause end, the message end.
    boundaries = sorted({sample for kind, _, _, sample in events
                         if kind in (_EVENT_WORD, _EVENT_END, _EVENT_MSG_TERMINATED)} |
                        {len(samples)})
    words = []
    for pos, length, first in starts:
        chunk = text[pos - 1: pos - 1 + length]
        token = chunk.strip(" ,.?!;:\"")
        if not token:
            continue
        limit = next((b for b in boundaries if b > first), len(samples))
        lo, hi = first // hop, max(first // hop + 1, limit // hop)
        loud = np.flatnonzero(rms[lo:hi] > _SILENCE_RMS)
        last = (lo + loud[-1] + 1) * hop if loud.size else limit
        end = min(max(last, first + hop), limit)
        words.append(SpokenWord(token, pos - 1, first / sample_rate, float(end) / sample_rate))
    return tuple(words)


_SPEAKER: Speaker | None = None


def speaker() -> Speaker:
    """The process's espeak-ng engine, created on first use."""
    global _SPEAKER
    if _SPEAKER is None:
        _SPEAKER = Speaker()
    return _SPEAKER


def fresh_process_context() -> multiprocessing.context.BaseContext:
    """Fresh worker processes: a forkserver whose server imported this module, no espeak yet.

    ("forkserver": clean children, also safe under threaded parents such as Prefect workers.)
    Reproducible speech needs a fresh process per episode: see `ground_truth.generate_truth`.
    """
    context = multiprocessing.get_context("forkserver")
    # The preload list is process-wide and other stages set theirs (tasks/pose/batch.py): add
    # to it instead of replacing it, so whichever stage starts the server first serves both.
    current = getattr(multiprocessing.forkserver._forkserver, "_preload_modules", None) or []
    context.set_forkserver_preload(list(dict.fromkeys([*current, __name__])))
    return context


def trim_silence(utterance: Utterance) -> Utterance:
    """Cut leading/trailing silence: the audio starts at the first and ends at the last word."""
    if not utterance.words:
        return utterance
    sr = utterance.sample_rate
    first = int(utterance.words[0].start_s * sr)
    last = int(np.ceil(utterance.words[-1].end_s * sr))
    shift = first / sr
    words = tuple(SpokenWord(w.text, w.char_start, w.start_s - shift, w.end_s - shift)
                  for w in utterance.words)
    return Utterance(utterance.samples[first:last].copy(), sr, words)
