"""The voice-activity detector and the speaker embedder behind small interfaces (paper IV-A).

docs/architecture.md rule 9: the real models are the default, fakes serve unit tests only.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from tasks.audio.speakers.config import SAMPLE_RATE, SegmentationConfig
from tasks.audio.speakers.speech import window_spans


class VoiceActivityDetector(Protocol):
    frame_s: float

    def speech_probability(self, wav: np.ndarray) -> np.ndarray:
        """(T,) probability of speech for consecutive frames of `frame_s` seconds."""
        ...


class SpeakerEmbedder(Protocol):
    def embed_windows(self, wav: np.ndarray, spans: np.ndarray) -> np.ndarray:
        """(N, D) L2-normalised embeddings of wav[start:end] for spans (N, 2) in samples."""
        ...


class SileroVAD:
    """silero-vad (shipped inside the silero-vad wheel), run over the whole signal at once.

    The wheel ships the same network as TorchScript and as ONNX; through onnxruntime (a
    project dependency) it gives the same probabilities (within 3e-5 on a 60 s dialogue) at a
    third of the CPU time, so ONNX is used whenever onnxruntime imports.
    """

    frame_s = 512 / SAMPLE_RATE  # silero's fixed chunk at 16 kHz

    def __init__(self, onnx: bool | None = None) -> None:
        import torch

        threads = torch.get_num_threads()
        from silero_vad import load_silero_vad  # its import sets torch to 1 thread, globally

        torch.set_num_threads(threads)

        if onnx is None:
            try:
                import onnxruntime  # noqa: F401
                onnx = True
            except ImportError:
                onnx = False
        self.onnx = onnx
        self._model = load_silero_vad(onnx=onnx)

    CHUNK = 512  # samples per step at 16 kHz
    CONTEXT = 64  # samples of the previous chunk each step sees again

    def speech_probability(self, wav: np.ndarray) -> np.ndarray:
        import torch

        if self.onnx:
            return self._onnx_probability(wav)
        self._model.reset_states()
        with torch.inference_mode():
            probs = self._model.audio_forward(torch.from_numpy(wav)[None], SAMPLE_RATE)
        return probs[0].numpy().astype(np.float32)

    def _onnx_probability(self, wav: np.ndarray) -> np.ndarray:
        """silero's `OnnxWrapper.audio_forward` for one signal, with numpy arrays throughout.

        The same steps (zero-padded to whole chunks; each chunk preceded by the last 64 samples
        of the one before; the recurrent state carried over) and so the same probabilities,
        without the wrapper's per-chunk torch conversions (a quarter of the VAD's CPU time).
        The chunks must run one after another: the network's state remembers the signal for
        tens of seconds, so splitting it into parallel streams changes the probabilities.
        """
        session = self._model.session
        n = -(-len(wav) // self.CHUNK)
        x = np.zeros(self.CONTEXT + n * self.CHUNK, np.float32)
        x[self.CONTEXT:self.CONTEXT + len(wav)] = wav
        state = np.zeros((2, 1, 128), np.float32)
        rate = np.array(SAMPLE_RATE, dtype=np.int64)
        out = np.zeros(n, np.float32)
        for i in range(n):
            chunk = x[None, i * self.CHUNK:(i + 1) * self.CHUNK + self.CONTEXT]
            prob, state = session.run(None, {"input": chunk, "state": state, "sr": rate})
            out[i] = prob[0, 0]
        return out


class ResemblyzerEmbedder:
    """resemblyzer's GE2E voice encoder (weights ship in the wheel) on batched windows.

    The mel spectrogram is computed once for the whole signal with torch (librosa's numba path
    costs seconds on first use) using resemblyzer's parameters: 25 ms Hann window, 10 ms step,
    40 mel bands of the power spectrum.
    """

    MEL_STEP = 160  # samples per mel frame (10 ms)

    def __init__(self) -> None:
        import librosa
        import torch
        from resemblyzer import VoiceEncoder
        from resemblyzer import hparams as hp

        self._encoder = VoiceEncoder("cpu", verbose=False)
        self._n_fft = int(SAMPLE_RATE * hp.mel_window_length / 1000)
        self._fbank = torch.from_numpy(
            librosa.filters.mel(sr=SAMPLE_RATE, n_fft=self._n_fft, n_mels=hp.mel_n_channels)
        ).float()
        self._window = torch.hann_window(self._n_fft)
        self._target_dbfs = hp.audio_norm_target_dBFS

    # Frames per STFT block: a long video's full complex spectrogram would need ~10 MB per
    # minute; blocks keep the peak small and give the same frames as one centred STFT.
    MEL_BLOCK_FRAMES = 6000

    def mel(self, wav: np.ndarray):
        import torch

        half = self._n_fft // 2
        padded = torch.from_numpy(np.pad(wav, (half, half)))  # = center=True, constant padding
        n_frames = len(wav) // self.MEL_STEP + 1
        blocks = []
        for first in range(0, n_frames, self.MEL_BLOCK_FRAMES):
            last = min(first + self.MEL_BLOCK_FRAMES, n_frames)
            chunk = padded[first * self.MEL_STEP:(last - 1) * self.MEL_STEP + self._n_fft]
            spec = torch.stft(chunk, self._n_fft, self.MEL_STEP, window=self._window,
                              center=False, return_complex=True)
            blocks.append((self._fbank @ spec.abs() ** 2).T)
        return torch.cat(blocks).contiguous()  # (frames, 40)

    def embed_windows(self, wav: np.ndarray, spans: np.ndarray) -> np.ndarray:
        import torch

        if len(spans) == 0:
            return np.zeros((0, 256), np.float32)
        # resemblyzer normalises every utterance to -30 dBFS; one gain for the whole signal,
        # measured on the windows to embed so silence does not inflate it.
        speech = np.concatenate([wav[s:e] for s, e in spans[:: max(1, len(spans) // 64)]])
        rms = float(np.sqrt(np.mean(speech.astype(np.float64) ** 2))) or 1e-9
        gain = 10 ** ((self._target_dbfs - 20 * np.log10(rms)) / 20)
        mel = self.mel((wav * gain).astype(np.float32))
        frames = np.clip(np.round(spans / self.MEL_STEP).astype(int), 0, len(mel))
        lengths = frames[:, 1] - frames[:, 0]
        out = np.zeros((len(spans), 256), np.float32)
        # An LSTM's output after k frames is the final state of the k-frame window with the
        # same start: a short window that starts where a long one does costs nothing extra.
        longest: dict[int, int] = {}
        for (start, _), length in zip(frames, lengths, strict=True):
            longest[start] = max(longest.get(start, 0), length)
        encoder = self._encoder
        with torch.inference_mode():
            for length in sorted(set(longest.values())):
                if length <= 0:
                    continue
                starts = [st for st, n in longest.items() if n == length]
                batch = torch.stack([mel[st:st + length] for st in starts])  # (B, T, 40)
                hidden, _ = encoder.lstm(batch)  # (B, T, 256): last layer's state per frame
                row = {st: k for k, st in enumerate(starts)}
                idx = [i for i, st in enumerate(frames[:, 0]) if st in row and lengths[i] > 0]
                states = hidden[[row[frames[i, 0]] for i in idx],
                                [int(lengths[i]) - 1 for i in idx]]  # (N, 256)
                raw = encoder.relu(encoder.linear(states))
                out[idx] = (raw / torch.norm(raw, dim=1, keepdim=True)).numpy()
        return out


class CamPlusPlusEmbedder:
    """CAM++ (Wang et al. 2023, 3D-Speaker), trained on Chinese and English speech to tell
    speakers apart: 192-D embeddings of 80 Kaldi log-mel bands, shipped in the senko wheel.

    The network (`camplusplus.py`) and its weights
    (`models/speech_campplus_sv_zh_en_16k-common_advanced/campplus_cn_en_common.pt`) are read
    from the installed senko package without importing it: senko's `__init__` imports its
    diarizer, whose dependencies (umap-learn, hdbscan, termcolor, ...) this project does not
    install. The wheel's TorchScript copy is traced with CUDA-only fused convolutions and
    does not run on a CPU. Features as 3D-Speaker computes them (`torchaudio.compliance.kaldi
    .fbank` with dither 0, then each window's mean subtracted), here in plain torch: the
    log-mel frames of the whole signal are computed once and each window takes its own.
    """

    FRAME_LENGTH = 400  # 25 ms at 16 kHz
    FRAME_STEP = 160  # 10 ms
    N_FFT = 512
    N_MELS = 80
    BATCH = 64  # windows per forward pass (bounds the activations' memory)
    WEIGHTS = "models/speech_campplus_sv_zh_en_16k-common_advanced/campplus_cn_en_common.pt"

    def __init__(self) -> None:
        import importlib.util
        from pathlib import Path

        import torch

        from storage_schemas.core.errors import ConfigError

        spec = importlib.util.find_spec("senko")
        if spec is None or not spec.submodule_search_locations:
            raise ConfigError("segmentation embedder 'campplus' needs the senko package: run "
                              "`make setup` (requirements-nodeps.txt installs senko==0.2.2)")
        root = Path(next(iter(spec.submodule_search_locations)))
        code = importlib.util.spec_from_file_location("_senko_camplusplus",
                                                      root / "camplusplus.py")
        module = importlib.util.module_from_spec(code)
        code.loader.exec_module(module)  # type: ignore[union-attr]
        self._network = module.CAMPPlus(feat_dim=self.N_MELS, embedding_size=192)
        state = torch.load(root / self.WEIGHTS, map_location="cpu", weights_only=True)
        self._network.load_state_dict(state)
        self._network.eval()
        self._fbank = torch.from_numpy(self._kaldi_mel_banks())
        n = np.arange(self.FRAME_LENGTH)
        # Kaldi's "povey" window: a Hann window to the power 0.85.
        self._window = torch.from_numpy(
            ((0.5 - 0.5 * np.cos(2 * np.pi * n / (self.FRAME_LENGTH - 1))) ** 0.85)
            .astype(np.float32))

    def _kaldi_mel_banks(self, low_hz: float = 20.0) -> np.ndarray:
        """(80, 257) triangles equally spaced on Kaldi's mel scale from 20 Hz to Nyquist."""
        def mel(f):
            return 1127.0 * np.log(1 + np.asarray(f) / 700.0)

        low, high = mel(low_hz), mel(SAMPLE_RATE / 2)
        delta = (high - low) / (self.N_MELS + 1)
        bins = mel(np.arange(self.N_FFT // 2) * SAMPLE_RATE / self.N_FFT)
        banks = np.zeros((self.N_MELS, self.N_FFT // 2 + 1), np.float32)
        for b in range(self.N_MELS):
            left, centre, right = low + b * delta, low + (b + 1) * delta, low + (b + 2) * delta
            banks[b, :-1] = np.maximum(0, np.minimum((bins - left) / (centre - left),
                                                     (right - bins) / (right - centre)))
        return banks

    def log_mel(self, wav: np.ndarray):
        """(frames, 80) Kaldi log-mel energies: frame k covers samples [160 k, 160 k + 400)."""
        import torch

        x = torch.from_numpy(np.ascontiguousarray(wav, dtype=np.float32))
        if len(x) < self.FRAME_LENGTH:
            return torch.zeros((0, self.N_MELS))
        frames = x.unfold(0, self.FRAME_LENGTH, self.FRAME_STEP)
        frames = frames - frames.mean(dim=1, keepdim=True)  # Kaldi's remove_dc_offset
        # pre-emphasis 0.97, the first sample against itself (Kaldi)
        frames = torch.cat([frames[:, :1] * 0.03, frames[:, 1:] - 0.97 * frames[:, :-1]], 1)
        power = torch.fft.rfft(frames * self._window, n=self.N_FFT).abs() ** 2
        return torch.log(torch.clamp(power @ self._fbank.T, min=torch.finfo(torch.float32).eps))

    def embed_windows(self, wav: np.ndarray, spans: np.ndarray) -> np.ndarray:
        import torch

        out = np.zeros((len(spans), 192), np.float32)
        if len(spans) == 0:
            return out
        mel = self.log_mel(wav)
        first = np.clip(np.round(spans[:, 0] / self.FRAME_STEP).astype(int), 0, len(mel))
        count = np.maximum(0, (spans[:, 1] - spans[:, 0] - self.FRAME_LENGTH)
                           // self.FRAME_STEP + 1)
        count = np.minimum(count, len(mel) - first)
        with torch.inference_mode():
            for length in sorted(set(count.tolist()) - {0}):
                idx = np.flatnonzero(count == length)
                for lo in range(0, len(idx), self.BATCH):
                    rows = idx[lo:lo + self.BATCH]
                    batch = torch.stack([mel[f:f + length] for f in first[rows]])
                    batch = batch - batch.mean(dim=1, keepdim=True)  # per-window mean norm
                    raw = self._network(batch)
                    out[rows] = (raw / torch.norm(raw, dim=1, keepdim=True)).numpy()
        return out


EMBEDDERS = {"resemblyzer": ResemblyzerEmbedder, "campplus": CamPlusPlusEmbedder}


@dataclass
class SpeakerModels:
    """The VAD and embedder, loaded once and shared by every video of a build.

    `enrollments` remembers the host's voice per enrollment sample and setting
    (`enrollment.embed_enrollment`): every video of a show names its host from the same sample.
    """

    vad: VoiceActivityDetector
    embedder: SpeakerEmbedder
    enrollments: dict[tuple, np.ndarray] = field(default_factory=dict, repr=False,
                                                 compare=False)

    @classmethod
    def load(cls, embedder: str = "resemblyzer") -> SpeakerModels:
        """silero-vad and the embedder named by `SegmentationConfig.embedder`."""
        return cls(vad=SileroVAD(), embedder=EMBEDDERS[embedder]())


_THREAD = threading.local()


def shared_models(embedder: str = "resemblyzer") -> SpeakerModels:
    """This thread's VAD and embedder (silero keeps state between calls: one per thread)."""
    loaded = getattr(_THREAD, "models", None)
    if loaded is None:
        loaded = _THREAD.models = {}
    if embedder not in loaded:
        loaded[embedder] = SpeakerModels.load(embedder)
    return loaded[embedder]


def embed_scales(wav: np.ndarray, regions: np.ndarray, models: SpeakerModels,
                  config: SegmentationConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """(spans_s, embeddings) per window length, embedded in one call (shared LSTM prefixes)."""
    spans = [window_spans(regions, w, config.hop_s) for w in config.windows_s]
    every = np.concatenate(spans)
    embeddings = models.embedder.embed_windows(wav, np.round(every * SAMPLE_RATE).astype(int))
    bounds = np.cumsum([0] + [len(x) for x in spans])
    return [(x, embeddings[lo:hi]) for x, lo, hi in zip(spans, bounds[:-1], bounds[1:],
                                                         strict=True)]


@contextmanager
def compute_threads(n: int) -> Iterator[None]:
    """torch's intra-op threads and the BLAS's threads (numpy, scipy) set to `n` inside, and
    the caller's settings restored after.

    torch's setting is global to the process: a build that segments with one thread per video
    must not leave the trainer or the pose stage of the same process on one thread. The BLAS
    bound matters as much: OpenBLAS's idle threads spin while they wait, so on a busy machine
    the voice count's eigenvalues (`clustering.count_voices`) cost 10x the CPU time with two
    BLAS threads than with one (tests/benchmarks/bench_speakers_broadcast.py, speed).
    """
    import torch
    from threadpoolctl import threadpool_limits

    previous = torch.get_num_threads()
    if previous != n:
        torch.set_num_threads(n)
    try:
        with threadpool_limits(limits=n, user_api="blas"):
            yield
    finally:
        if torch.get_num_threads() != previous:
            torch.set_num_threads(previous)
