"""The seq2seq models' sizes (Hua et al., V; VI-A), apart from the torch modules.

A plain dataclass with no torch import: the build and the command line read training settings
(a manifest's `[train.model]`) without loading torch. `models.seq2seq` builds the modules.
"""

from __future__ import annotations

from dataclasses import dataclass

# Roles a role-input model tells apart (gesturebot: host, guest; `role_input`).
ROLE_COUNT = 2
# Prosody features per step a prosody-input model reads (`prosody`): whether the step's audio
# is known, its energy, its voiced fraction and its pitch (0 where the audio is not known).
PROSODY_DIM = 4


@dataclass(frozen=True)
class Seq2SeqConfig:
    """Sizes of the listening/speaking models.

    The data sizes have no defaults: the caller takes them from the data it trains on (the
    paper's are 360 / 360 / 7, declared with the skeleton in `storage_schemas.core.skeleton`).
    """

    # Word vector size (360-D Word2Vec in the paper, equal to the step size by design, V).
    word_dim: int
    # One step = 10 frames x 36 coordinates (paper V): 360.
    step_dim: int
    # LSTM units in encoder and decoder: 7 words / 70 frames (paper VI-A).
    max_steps: int
    # The paper does not state the LSTM width; 360 matches its 360-D features (its decoder fed
    # each output straight back as the next input). A linear output layer maps H -> S, so any
    # width works; the benchmark's "paper size" is this default.
    hidden_size: int = 360
    # The paper uses one LSTM layer per encoder/decoder.
    num_layers: int = 1
    # Beyond the paper (off = the paper's model). Attention over the words: each decoder step
    # also reads a softmax-weighted sum of the text encoder's per-word outputs (dot-product
    # attention, as in the speaking model of Yoon et al. 2019), so a gesture can follow the
    # word that triggers it instead of one sentence summary.
    attention: bool = False
    # Dropout on the decoder's inputs and outputs in training (0: none, the paper).
    dropout: float = 0.0
    # Beyond the paper (off = the paper's model). Word timing: decoder step t also reads the
    # vectors of the words spoken in step t and in step t + 1 (the mean where several fall in
    # one step, zero where none), so a gesture can come at its word. The paper's model only
    # sees the words' order; on the Synth Show half of the words are 1-3 steps away from the
    # step their position in the window would say. A word's step is the one its midpoint
    # falls in.
    word_timing: bool = False
    # Beyond the paper (off = the paper's model). Role input: every decoder step also reads
    # whose motion it makes, one-hot over ROLE_COUNT roles (gesturebot's samples: 0 host,
    # 1 guest). People gesture differently (the Synth Show's host is right-handed, the guest
    # left-handed, and each points to the other's side); a model fitted to both without it
    # averages their gestures. Generation without a role makes role 0's.
    role_input: bool = False
    # Beyond the paper (off = the paper's model). Word onsets: decoder step t also reads, for
    # each frame of step t and of step t + 1, whether a word starts there and whether one
    # ends there (4 x frames_per_step inputs). Word timing gives a step its words but not
    # where in the step's 0.4 s they begin, while a gesture's stroke comes at a fixed lag
    # after its word's onset (a question's palms-up at its last word's end).
    word_onsets: bool = False
    # Frames in one step (paper V: 10 at 25 fps); the word-onset input's resolution.
    frames_per_step: int = 10
    # Beyond the paper (off = the paper's model). Prosody input: decoder step t also reads
    # the PROSODY_DIM prosody features (pitch and energy of the speech) of step t and of
    # step t + 1, where speech stress is heard rather than read from the words.
    prosody: bool = False

    def __post_init__(self) -> None:
        for name in ("word_dim", "step_dim", "max_steps", "hidden_size", "num_layers",
                     "frames_per_step"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"Seq2SeqConfig.{name} must be a positive integer, got {value!r}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"Seq2SeqConfig.dropout must be in [0, 1), got {self.dropout!r}")
