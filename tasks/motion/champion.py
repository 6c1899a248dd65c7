"""Registered models for synthesis and serving: `models:/gesturebot-<kind>@<alias>` loaded once.

A registered version is a served model (tasks/learning/served_model.py): its network, word
vectors and statistics travel with it. Versions registered before served models existed are
plain torch models; their word vectors and statistics are then read from the data root.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from prefect import task
from prefect.cache_policies import NO_CACHE

from storage_schemas.core.errors import InputError
from storage_schemas.core.settings import Settings
from tasks.learning import registry, served_model
from tasks.learning.served_model import MotionGenerator

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class RegisteredModel:
    """A registry version and the generator it serves."""

    generator: MotionGenerator
    name: str
    version: str
    run_id: str = ""

    @property
    def kind(self) -> str:
        return self.generator.kind

    @property
    def method(self) -> str:
        return self.generator.card.method

    @property
    def show(self) -> str:
        return self.generator.card.show

    @property
    def label(self) -> str:
        return f"{self.name} v{self.version}"


def load_registered_model(settings: Settings, kind: str,
                          alias: str = registry.CHAMPION) -> RegisteredModel:
    """The registry's `kind` model at `alias` (e.g. champion) or version number."""
    from mlflow.exceptions import MlflowException
    from mlflow.models import get_model_info

    from tasks.core import mlflow_store

    client = mlflow_store.configure(settings)
    name = registry.model_name(kind)
    try:
        version = client.get_model_version(name, alias) if alias.isdigit() else \
            client.get_model_version_by_alias(name, alias)
    except MlflowException as exc:
        raise InputError(
            f"no registered model {name}@{alias} in {settings.mlflow_tracking_uri}: train one "
            f"(`gesturebot train`) or name an existing alias/version ({exc.message[:120]})"
        ) from None
    uri = f"models:/{name}/{version.version}"
    if "pytorch" in get_model_info(uri).flavors:  # registered before served models
        generator = served_model.generator_for(
            settings, served_model.load_network(uri), version.tags.get("gesturebot.show", ""),
            kind, version.tags.get("gesturebot.method", "vector"))
    else:
        generator = served_model.load_generator(uri)
    log.info("loaded %s version %s (%s, method %s)", name, version.version, kind,
             generator.card.method)
    return RegisteredModel(generator, name, str(version.version), version.run_id or "")


@task(name="load_model", retries=1, retry_delay_seconds=2, cache_policy=NO_CACHE)
def load_model(settings: Settings, kind: str, alias: str = registry.CHAMPION
               ) -> RegisteredModel:
    """Load the registered `kind` model at `alias` (network, word vectors, statistics)."""
    return load_registered_model(settings, kind, alias)
