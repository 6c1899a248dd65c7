"""The paper's seq2seq listening and speaking models (Hua et al., V; Fig. "architecture").

Shapes: B batch, T steps (max_steps = 7 LSTM units in the paper, VI-A), W word dimension (360),
S step dimension (360 = 10 frames x 36), H hidden size, N LSTM layers.

- TextEncoder: LSTM over the word vectors of a sentence (zero-padded at the tail).
- KeypointEncoder: LSTM over the speaker's 360-D steps (listening model only).
- Fusion: the two encoders' final (h, c) states are added element-wise (paper V).
- KeypointDecoder: LSTM that generates T steps one at a time; the first unit starts from the
  (fused) encoder state, every later unit takes the previous prediction as its input (paper V).
  The same autoregressive path is used in training and generation (no teacher forcing, as in
  the paper), so what is trained is exactly what runs on the robot.

Variants beyond the paper (`Seq2SeqConfig`; all off = the paper's model): attention over the
words, dropout, word timing (each decoder step also reads the words spoken in its own and
the next step, from `word_steps`: the step each word's midpoint falls in), word onsets (each
decoder step also reads in which frames of its own and the next step a word starts or ends,
from `word_times`), prosody (each decoder step also reads the pitch and energy of its own and
the next step, `prosody`) and role input (each decoder step also reads whose motion it makes,
`role`).

Pure torch: no file I/O, no MLflow, no Prefect (docs/architecture.md, rule 8).
"""

from __future__ import annotations

from typing import ClassVar

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from models.config import PROSODY_DIM, ROLE_COUNT, Seq2SeqConfig

State = tuple[Tensor, Tensor]  # (h, c), each (N, B, H)


class _CellStack(nn.Module):
    """N stacked LSTM cells advanced one time step per call.

    Cells instead of `nn.LSTM`: measured here, one `nn.LSTM` call costs ~1.3 ms of fixed
    overhead on CPU against ~0.2 ms for an `nn.LSTMCell` step, and the decoder runs one
    step per call by construction (its input is its own previous prediction).
    """

    def __init__(self, input_dim: int, config: Seq2SeqConfig) -> None:
        super().__init__()
        sizes = [input_dim] + [config.hidden_size] * (config.num_layers - 1)
        self.cells = nn.ModuleList(nn.LSTMCell(size, config.hidden_size) for size in sizes)

    def forward(self, x: Tensor, state: State) -> tuple[Tensor, State]:
        """x (B, D), (h, c) each (N, B, H) -> top output (B, H), new (h, c)."""
        hs, cs = [], []
        for layer, cell in enumerate(self.cells):
            h, c = cell(x, (state[0][layer], state[1][layer]))  # (B, H) each
            hs.append(h)
            cs.append(c)
            x = h
        return x, (torch.stack(hs), torch.stack(cs))


def _lstm_update(gates: Tensor, c: Tensor) -> State:
    """One LSTM state update (paper eq. for i, f, o, c~, c, h) from pre-activations.

    gates (B, 4H) in torch's (i, f, g, o) order, c (B, H) -> new (h, c), each (B, H);
    the same arithmetic as `nn.LSTMCell`.
    """
    i, f, g, o = gates.chunk(4, dim=1)  # (B, H) each
    c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
    return torch.sigmoid(o) * torch.tanh(c), c


def words_per_step(word_vectors: Tensor, word_mask: Tensor, word_steps: Tensor | None,
                   max_steps: int) -> Tensor:
    """The words spoken in each step: (B, T_w, W) vectors, (B, T_w) mask and (B, T_w) step
    indices (long; the step each word's midpoint falls in) -> (B, max_steps + 1, W), row t
    the mean vector of step t's words (zero without one; the last row is always zero, the
    "next step" of the last step). `word_steps` None: word i is spoken in step i, the
    served models' one 0.4 s step per word (paper V).
    """
    if word_steps is None:
        word_steps = torch.arange(word_mask.shape[1], device=word_mask.device).expand_as(
            word_mask)
    valid = word_mask & (word_steps >= 0) & (word_steps < max_steps)  # (B, T_w)
    slots = torch.where(valid, word_steps, max_steps).long()  # invalid -> the spare slot
    assign = F.one_hot(slots, max_steps + 1).to(word_vectors.dtype)  # (B, T_w, T + 1)
    assign = assign * valid.unsqueeze(2).to(word_vectors.dtype)
    sums = torch.einsum("bwt,bwd->btd", assign, word_vectors)  # (B, T + 1, W)
    counts = assign.sum(dim=1).clamp(min=1.0).unsqueeze(2)  # (B, T + 1, 1)
    return sums / counts


def onset_frames(word_times: Tensor | None, word_mask: Tensor, max_steps: int,
                 frames_per_step: int) -> Tensor:
    """Where words start and end, frame by frame: (B, T_w, 2) start and end times in frames
    from the window's first frame (float) and the (B, T_w) mask -> (B, max_steps + 1, 2F),
    row t: F flags "a word starts in this frame of step t", then F flags "a word ends in it"
    (the last row is always zero, the "next step" of the last step). Times outside the
    window's max_steps x F frames are left out. `word_times` None: word i fills step i (starts
    at its first frame, ends in its last), the served models' one 0.4 s step per word
    (paper V).
    """
    batch, n_words = word_mask.shape
    if word_times is None:
        starts = torch.arange(n_words, device=word_mask.device, dtype=torch.float32)
        starts = (starts * frames_per_step).expand(batch, n_words)
        word_times = torch.stack([starts, starts + frames_per_step - 1], dim=2)
    frames = max_steps * frames_per_step
    index = torch.floor(word_times).long()  # (B, T_w, 2)
    valid = word_mask.unsqueeze(2) & (index >= 0) & (index < frames)
    slots = torch.where(valid, index, frames)  # invalid -> a spare slot, dropped below
    flags = F.one_hot(slots, frames + 1)[..., :frames]  # (B, T_w, 2, frames)
    flags = (flags * valid.unsqueeze(3)).amax(dim=1).to(torch.float32)  # (B, 2, frames)
    flags = F.pad(flags, (0, frames_per_step))  # the zero row T
    flags = flags.reshape(batch, 2, max_steps + 1, frames_per_step)
    return flags.permute(0, 2, 1, 3).reshape(batch, max_steps + 1, 2 * frames_per_step)


class _MaskedEncoder(nn.Module):
    """An LSTM whose final state is the state after each sequence's last valid element."""

    def __init__(self, input_dim: int, config: Seq2SeqConfig) -> None:
        super().__init__()
        sizes = [input_dim] + [config.hidden_size] * (config.num_layers - 1)
        self.layers = nn.ModuleList(nn.LSTMCell(size, config.hidden_size) for size in sizes)

    def forward(self, x: Tensor, mask: Tensor) -> State:
        """x (B, T, D), mask (B, T) bool, valid elements first (tail padding) -> (h, c),
        each (N, B, H)."""
        return self.encode(x, mask)[1]

    def encode(self, x: Tensor, mask: Tensor) -> tuple[Tensor, State]:
        """Like forward, plus the top layer's output at every element (B, T, H).

        The state only advances on valid elements, so padding never enters it; a sequence
        with no valid element (a window without words) keeps the zero state and contributes
        nothing to the fusion. The input projection of all T elements is one matrix product
        (the recurrence only needs the hidden-state product per step): this halves the
        weight traffic that bounds a batch-1 generation on CPU.
        """
        inputs = x  # (B, T, D) for layer 1, then the previous layer's outputs (B, T, H)
        hs, cs = [], []
        for cell in self.layers:
            projected = F.linear(inputs, cell.weight_ih, cell.bias_ih)  # (B, T, 4H)
            h = x.new_zeros(x.shape[0], cell.hidden_size)  # (B, H)
            c = torch.zeros_like(h)  # (B, H)
            outputs = []
            for t in range(x.shape[1]):
                gates = projected[:, t] + F.linear(h, cell.weight_hh, cell.bias_hh)  # (B, 4H)
                h_next, c_next = _lstm_update(gates, c)
                valid = mask[:, t].unsqueeze(1)  # (B, 1)
                h = torch.where(valid, h_next, h)
                c = torch.where(valid, c_next, c)
                outputs.append(h)
            inputs = torch.stack(outputs, dim=1)  # (B, T, H)
            hs.append(h)
            cs.append(c)
        return inputs, (torch.stack(hs), torch.stack(cs))  # (B, T, H), (N, B, H) each


    def states(self, x: Tensor, mask: Tensor, state: State | None = None) -> State:
        """The state after every element, optionally continuing from `state`.

        x (B, T, D), mask (B, T) bool with valid elements first, state (h, c) each (N, B, H)
        (default zeros) -> (h, c) each (T, N, B, H): element t's entry is the state once the
        sequence's valid elements up to t are read (it stops advancing after the last one).
        Encoding a sequence in two parts, the second from the first's final state, gives the
        same state as encoding it whole: a live caller encodes only the elements it has not
        seen yet (a window's new word or keypoint step, paper V).
        """
        inputs = x
        hs, cs = [], []  # per layer: (T, B, H)
        for layer, cell in enumerate(self.layers):
            projected = F.linear(inputs, cell.weight_ih, cell.bias_ih)  # (B, T, 4H)
            if state is None:
                h = x.new_zeros(x.shape[0], cell.hidden_size)
                c = torch.zeros_like(h)
            else:
                h, c = state[0][layer], state[1][layer]  # (B, H)
            h_t, c_t = [], []
            for t in range(x.shape[1]):
                gates = projected[:, t] + F.linear(h, cell.weight_hh, cell.bias_hh)
                h_next, c_next = _lstm_update(gates, c)
                valid = mask[:, t].unsqueeze(1)
                h = torch.where(valid, h_next, h)
                c = torch.where(valid, c_next, c)
                h_t.append(h)
                c_t.append(c)
            inputs = torch.stack(h_t, dim=1)  # (B, T, H)
            hs.append(torch.stack(h_t))
            cs.append(torch.stack(c_t))
        return torch.stack(hs, dim=1), torch.stack(cs, dim=1)  # (T, N, B, H) each


class TextEncoder(_MaskedEncoder):
    """LSTM over a sentence's word vectors (paper V, green in the architecture figure)."""

    def __init__(self, config: Seq2SeqConfig) -> None:
        super().__init__(config.word_dim, config)


class KeypointEncoder(_MaskedEncoder):
    """LSTM over the speaker's keypoint steps (paper V, orange; listening model only)."""

    def __init__(self, config: Seq2SeqConfig) -> None:
        super().__init__(config.step_dim, config)


class KeypointDecoder(nn.Module):
    """LSTM generating keypoint steps autoregressively from an encoder state (paper V, blue)."""

    def __init__(self, config: Seq2SeqConfig) -> None:
        super().__init__()
        self.config = config
        extra = config.hidden_size if config.attention else 0  # the attention context
        if getattr(config, "word_timing", False):
            extra += 2 * config.word_dim  # the words of this step and of the next
        if getattr(config, "word_onsets", False):
            extra += 4 * config.frames_per_step  # onset/end flags of this step and the next
        if getattr(config, "prosody", False):
            extra += 2 * PROSODY_DIM  # the prosody of this step and of the next
        if getattr(config, "role_input", False):
            extra += ROLE_COUNT  # whose motion: one-hot role
        self.lstm = _CellStack(config.step_dim + extra, config)
        self.project = nn.Linear(config.hidden_size, config.step_dim)

    def _drop(self, x: Tensor) -> Tensor:
        # Functional, so models pickled before dropout existed still load and run.
        return F.dropout(x, self.config.dropout, self.training) if self.config.dropout else x

    def _context(self, h_top: Tensor, memory: Tensor, memory_mask: Tensor) -> Tensor:
        """Dot-product attention of h_top (B, H) over memory (B, T, H) -> context (B, H);
        zero where a sequence has no valid element."""
        scores = torch.einsum("bh,bth->bt", h_top, memory) / self.config.hidden_size ** 0.5
        scores = scores.masked_fill(~memory_mask, float("-inf"))  # (B, T)
        weights = torch.softmax(scores, dim=1).nan_to_num(0.0)  # all-masked rows -> 0
        return torch.einsum("bt,bth->bh", weights, memory)

    def forward(self, state: State, memory: Tensor | None = None,
                memory_mask: Tensor | None = None, targets: Tensor | None = None,
                teacher: Tensor | None = None, timed_words: Tensor | None = None,
                role: Tensor | None = None, onsets: Tensor | None = None,
                prosody: Tensor | None = None) -> Tensor:
        """(h, c) each (N, B, H) -> predicted steps (B, T, S).

        Step 1 starts from `state` with an all-zero "go" input; step t > 1 takes the
        prediction of step t - 1 as its input. With attention, `memory` (B, T_w, H) and
        `memory_mask` (B, T_w) are the text encoder's per-word outputs. Scheduled sampling
        (Bengio et al. 2015; training only): where `teacher` (B, T) is True, step t takes the
        true step t - 1 from `targets` (B, T, S) instead of its own prediction. With word
        timing, `timed_words` (B, T + 1, W) are the words of each step (`words_per_step`);
        step t reads rows t and t + 1. With role input, `role` (B,) long is whose motion each
        row makes (None: role 0). With word onsets, `onsets` (B, T + 1, 2F) are each step's
        frames where words start and end (`onset_frames`); step t reads rows t and t + 1.
        With prosody, `prosody` (B, T, PROSODY_DIM) are each step's features (None: all zero,
        the audio unknown); step t reads rows t and t + 1 (zero after the last).
        """
        h = state[0]
        previous = h.new_zeros(h.shape[1], self.config.step_dim)  # (B, S) go input
        one_hot = None
        if getattr(self.config, "role_input", False):
            if role is None:
                role = torch.zeros(h.shape[1], dtype=torch.long, device=h.device)
            one_hot = F.one_hot(role.long(), ROLE_COUNT).to(h.dtype)  # (B, ROLE_COUNT)
        timed_prosody = None
        if getattr(self.config, "prosody", False):
            if prosody is None:
                prosody = h.new_zeros(h.shape[1], self.config.max_steps, PROSODY_DIM)
            timed_prosody = F.pad(prosody.to(h.dtype), (0, 0, 0, 1))  # (B, T + 1, P)
        outputs = []
        for t in range(self.config.max_steps):
            if teacher is not None and targets is not None and t > 0:
                previous = torch.where(teacher[:, t, None], targets[:, t - 1], previous)
            step_input = self._drop(previous)  # (B, S)
            if self.config.attention:
                context = self._context(state[0][-1], memory, memory_mask)  # (B, H)
                step_input = torch.cat([step_input, context], dim=1)  # (B, S + H)
            if timed_words is not None or getattr(self.config, "word_timing", False):
                if timed_words is None:
                    raise ValueError("a word-timing decoder needs timed_words")
                step_input = torch.cat([step_input, timed_words[:, t],
                                        timed_words[:, t + 1]], dim=1)  # (B, ... + 2W)
            if getattr(self.config, "word_onsets", False):
                if onsets is None:
                    raise ValueError("a word-onset decoder needs onsets")
                step_input = torch.cat([step_input, onsets[:, t], onsets[:, t + 1]],
                                       dim=1)  # (B, ... + 4F)
            if timed_prosody is not None:
                step_input = torch.cat([step_input, timed_prosody[:, t],
                                        timed_prosody[:, t + 1]], dim=1)  # (B, ... + 2P)
            if one_hot is not None:
                step_input = torch.cat([step_input, one_hot], dim=1)  # (B, ... + ROLE_COUNT)
            out, state = self.lstm(step_input, state)  # (B, H)
            previous = self.project(self._drop(out))  # (B, S)
            outputs.append(previous)
        return torch.stack(outputs, dim=1)  # (B, T, S)


class SpeakingModel(nn.Module):
    """Response sentence -> the speaker's keypoint steps (paper V, speaking phase)."""

    KIND: ClassVar[str] = "speaking"

    def __init__(self, config: Seq2SeqConfig) -> None:
        super().__init__()
        self.config = config
        self.text_encoder = TextEncoder(config)
        self.decoder = KeypointDecoder(config)

    def forward(self, word_vectors: Tensor, word_mask: Tensor, targets: Tensor | None = None,
                teacher: Tensor | None = None, word_steps: Tensor | None = None,
                role: Tensor | None = None, word_times: Tensor | None = None,
                prosody: Tensor | None = None) -> Tensor:
        """word_vectors (B, T, W), word_mask (B, T) bool -> steps (B, T, S); `targets` and
        `teacher` (B, T) only for scheduled sampling in training (KeypointDecoder);
        `word_steps` (B, T) long, each word's step, for word timing (None: word i in step i);
        `role` (B,) long, whose motion, for role input (None: role 0); `word_times` (B, T, 2)
        each word's start and end frame in the window, for word onsets (None: word i fills
        step i); `prosody` (B, T, PROSODY_DIM) per step, for prosody input (None: unknown)."""
        memory, state = self.text_encoder.encode(word_vectors, word_mask)  # (B, T, H), (N, B, H)
        timed = _timed(self.config, word_vectors, word_mask, word_steps)
        return self.decoder(state, memory, word_mask, targets, teacher, timed, role,
                            _onsets(self.config, word_times, word_mask), prosody)

    @torch.inference_mode()
    def generate(self, word_vectors: Tensor, word_mask: Tensor,
                 word_steps: Tensor | None = None, role: Tensor | None = None,
                 word_times: Tensor | None = None, prosody: Tensor | None = None) -> Tensor:
        """Inference: like forward, in eval mode without autograd; (B, T, S)."""
        self.eval()
        return self(word_vectors, word_mask, word_steps=word_steps, role=role,
                    word_times=word_times, prosody=prosody)


class ListeningModel(nn.Module):
    """Speaker's sentence + speaker's keypoint steps -> listener's steps (paper V)."""

    KIND: ClassVar[str] = "listening"

    def __init__(self, config: Seq2SeqConfig) -> None:
        super().__init__()
        self.config = config
        self.text_encoder = TextEncoder(config)
        self.keypoint_encoder = KeypointEncoder(config)
        self.decoder = KeypointDecoder(config)

    def forward(
        self, word_vectors: Tensor, word_mask: Tensor, input_steps: Tensor, step_mask: Tensor,
        targets: Tensor | None = None, teacher: Tensor | None = None,
        word_steps: Tensor | None = None, role: Tensor | None = None,
        word_times: Tensor | None = None, prosody: Tensor | None = None,
    ) -> Tensor:
        """word_vectors (B, T, W), word_mask (B, T), input_steps (B, T, S), step_mask (B, T)
        -> listener's steps (B, T, S); `targets`/`teacher`/`word_steps`/`role`/`word_times`/
        `prosody` as in SpeakingModel (`role`: the listener's; `prosody`: the speaker's)."""
        memory, (h_text, c_text) = self.text_encoder.encode(word_vectors, word_mask)
        h_keys, c_keys = self.keypoint_encoder(input_steps, step_mask)  # (N, B, H) each
        timed = _timed(self.config, word_vectors, word_mask, word_steps)
        # Paper V: "they are fused by element-wise addition and passed into the decoder".
        return self.decoder((h_text + h_keys, c_text + c_keys), memory, word_mask, targets,
                            teacher, timed, role, _onsets(self.config, word_times, word_mask),
                            prosody)

    @torch.inference_mode()
    def generate(
        self, word_vectors: Tensor, word_mask: Tensor, input_steps: Tensor, step_mask: Tensor,
        word_steps: Tensor | None = None, role: Tensor | None = None,
        word_times: Tensor | None = None, prosody: Tensor | None = None,
    ) -> Tensor:
        """Inference: like forward, in eval mode without autograd; (B, T, S)."""
        self.eval()
        return self(word_vectors, word_mask, input_steps, step_mask, word_steps=word_steps,
                    role=role, word_times=word_times, prosody=prosody)


def _timed(config: Seq2SeqConfig, word_vectors: Tensor, word_mask: Tensor,
           word_steps: Tensor | None) -> Tensor | None:
    # getattr: a network pickled before word timing existed has no such config field
    if not getattr(config, "word_timing", False):
        return None
    return words_per_step(word_vectors, word_mask, word_steps, config.max_steps)


def _onsets(config: Seq2SeqConfig, word_times: Tensor | None,
            word_mask: Tensor) -> Tensor | None:
    # getattr: a network pickled before word onsets existed has no such config field
    if not getattr(config, "word_onsets", False):
        return None
    return onset_frames(word_times, word_mask, config.max_steps,
                        getattr(config, "frames_per_step", 10))


MODEL_CLASSES: dict[str, type[SpeakingModel] | type[ListeningModel]] = {
    SpeakingModel.KIND: SpeakingModel,
    ListeningModel.KIND: ListeningModel,
}


def build_model(kind: str, config: Seq2SeqConfig) -> nn.Module:
    """A fresh `ListeningModel` or `SpeakingModel` for `kind` ('listening' | 'speaking')."""
    try:
        return MODEL_CLASSES[kind](config)
    except KeyError:
        raise ValueError(f"unknown model kind {kind!r}; expected one of "
                         f"{sorted(MODEL_CLASSES)}") from None
