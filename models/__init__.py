"""gesturebot models: pure torch (no I/O, no MLflow, no Prefect).

The names below are loaded on first use (PEP 562 `__getattr__`), so importing
`models.config` (the sizes, read by the build and the command line) does not load torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "KeypointDecoder": "models.seq2seq",
    "KeypointEncoder": "models.seq2seq",
    "ListeningModel": "models.seq2seq",
    "Scores": "models.metrics",
    "Seq2SeqConfig": "models.config",
    "SpeakingModel": "models.seq2seq",
    "TextEncoder": "models.seq2seq",
    "build_model": "models.seq2seq",
    "per_sample_loss": "models.losses",
    "score": "models.metrics",
    "seq2seq_loss": "models.losses",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'models' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
