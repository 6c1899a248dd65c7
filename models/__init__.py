"""gesturebot models: pure torch (no I/O, no MLflow, no Prefect)."""

from models.losses import per_sample_loss, seq2seq_loss
from models.metrics import Scores, score
from models.seq2seq import (
    KeypointDecoder,
    KeypointEncoder,
    ListeningModel,
    Seq2SeqConfig,
    SpeakingModel,
    TextEncoder,
    build_model,
)

__all__ = [
    "KeypointDecoder",
    "KeypointEncoder",
    "ListeningModel",
    "Scores",
    "Seq2SeqConfig",
    "SpeakingModel",
    "TextEncoder",
    "build_model",
    "per_sample_loss",
    "score",
    "seq2seq_loss",
]
