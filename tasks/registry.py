"""Stage `promote_champion`: the model registry (gesturebot-listening / gesturebot-speaking).

Every trained model is registered as a new version of its kind's registered model. The
`champion` alias (what a robot loads: ``models:/gesturebot-speaking@champion``) moves to a new
version only when it beats the current champion in L (eq. 4) on the SAME test set.
"""

from __future__ import annotations

from collections.abc import Mapping

import mlflow
from mlflow.entities.model_registry import ModelVersion

from tasks import tracking
from tasks.errors import ConfigError
from tasks.settings import Settings

MODEL_NAMES = {"listening": "gesturebot-listening", "speaking": "gesturebot-speaking"}
CHAMPION = "champion"


def model_name(kind: str) -> str:
    try:
        return MODEL_NAMES[kind]
    except KeyError:
        raise ConfigError(f"no registered model for kind {kind!r}: use one of "
                          f"{sorted(MODEL_NAMES)}") from None


def register_model(settings: Settings, model_uri: str, kind: str,
                   tags: Mapping[str, str] | None = None) -> ModelVersion:
    """Register a logged model as a new version of its kind's registered model."""
    tracking.configure(settings)
    return mlflow.register_model(model_uri, model_name(kind), tags=dict(tags or {}))
