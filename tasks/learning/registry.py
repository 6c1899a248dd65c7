"""Stage `promote_champion`: the model registry (gesturebot-listening / gesturebot-speaking).

Every trained model is registered as a new version of its kind's registered model
(tasks/learning/train.py); evaluation records its test L and the test set's fingerprint on the
version (tasks/learning/evaluate.py). The `champion` alias, what a robot loads
(``models:/gesturebot-speaking@champion``), moves to a candidate version only when the
candidate beats the current champion in L (eq. 4) on the SAME test set:

- same test-set fingerprint: the recorded L values are compared;
- different test sets (the samples were rebuilt, or another show): the champion is scored
  on the candidate's test set (its samples are loaded again and checked against the
  recorded fingerprint) and that L is compared;
- a champion trained on another normalisation method reads another representation: it
  cannot be scored on the candidate's test set, so it is kept unless `force` is set.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass

import mlflow
from mlflow.entities.model_registry import ModelVersion
from mlflow.exceptions import MlflowException
from prefect import task

from models.metrics import score
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import N_KEYPOINTS
from storage_schemas.core.vocab import KINDS
from tasks.core import mlflow_store
from tasks.core.retries import transient_only
from tasks.learning import served_model
from tasks.learning.sample_sets import load_samples, predict_all

log = logging.getLogger(__name__)

MODEL_NAMES = {kind: f"gesturebot-{kind}" for kind in KINDS}
CHAMPION = "champion"
TEST_L = "gesturebot.test_L"
TEST_L_MEAN_POSE = "gesturebot.test_L_mean_pose"
TEST_FINGERPRINT = "gesturebot.test_fingerprint"


def model_name(kind: str) -> str:
    try:
        return MODEL_NAMES[kind]
    except KeyError:
        raise ConfigError(f"no registered model for kind {kind!r}: use one of "
                          f"{sorted(MODEL_NAMES)}") from None


REGISTERED_DESCRIPTIONS = {
    "speaking": "gesturebot speaking models (Hua et al., paper V): the robot's words -> its body "
                "motion and a Pepper timeline. The `champion` alias is the best on the test set.",
    "listening": "gesturebot listening models (Hua et al., paper V): the human's words and motion "
                 "-> the robot's listening motion and a Pepper timeline. The `champion` alias is "
                 "the best on the test set.",
}


def register_model(settings: Settings, model_uri: str, kind: str,
                   tags: Mapping[str, str] | None = None,
                   description: str | None = None) -> ModelVersion:
    """Register a logged model as a new version of its kind's registered model."""
    mlflow_store.configure(settings)
    name = model_name(kind)
    version = mlflow.register_model(model_uri, name, tags=dict(tags or {}))
    client = mlflow_store.client(settings)
    if not client.get_registered_model(name).description:
        client.update_registered_model(name, description=REGISTERED_DESCRIPTIONS[kind])
    if description:
        version = client.update_model_version(name, version.version, description=description)
    return version


def record_test_scores(settings: Settings, name: str, version: str, test_fingerprint: str,
                       test_L: float, test_L_mean_pose: float) -> None:
    """Tag a version with its test L and which test set it was measured on."""
    client = mlflow_store.client(settings)
    for key, value in ((TEST_FINGERPRINT, test_fingerprint), (TEST_L, repr(test_L)),
                       (TEST_L_MEAN_POSE, repr(test_L_mean_pose))):
        client.set_model_version_tag(name, version, key, value)


@dataclass(frozen=True)
class PromotionResult:
    """Whether `champion` moved, and the comparison that decided it."""

    name: str
    version: str
    promoted: bool
    reason: str
    candidate_L: float
    champion_version: str | None  # the champion before the decision
    champion_L: float | None  # on the candidate's test set


def _champion(client, name: str) -> ModelVersion | None:
    try:
        return client.get_model_version_by_alias(name, CHAMPION)
    except MlflowException:
        return None


def _test_L_on_candidate_set(settings: Settings, champion: ModelVersion,
                             candidate: ModelVersion) -> float:
    """L of the champion model on the candidate's test set (reloaded and checked)."""
    tags = candidate.tags
    test_set = load_samples(settings, tags["gesturebot.show"], tags["gesturebot.kind"],
                            tags["gesturebot.method"], tags["gesturebot.learning_target"])["test"]
    if test_set.fingerprint() != tags[TEST_FINGERPRINT]:
        raise InputError(
            f"{candidate.name} version {candidate.version}: its test samples changed since it "
            "was evaluated; evaluate it again (evaluate_model) before promoting")
    mlflow_store.configure(settings)
    model = served_model.load_network(f"models:/{champion.name}/{champion.version}")
    return score(predict_all(model, test_set), test_set.target_steps, test_set.step_mask,
                 N_KEYPOINTS).L


def promote(settings: Settings, name: str, version: str, *, force: bool = False) -> \
        PromotionResult:
    """Move `champion` to `version` if it beats the current champion on the same test set."""
    client = mlflow_store.client(settings)
    candidate = client.get_model_version(name, version)
    if TEST_L not in candidate.tags or TEST_FINGERPRINT not in candidate.tags:
        raise InputError(f"{name} version {version} has no test score: evaluate it first "
                         "(evaluate_model) so it can be compared with the champion")
    candidate_L = float(candidate.tags[TEST_L])
    champion = _champion(client, name)
    champion_L: float | None = None
    if champion is None:
        promoted, reason = True, "no champion yet"
    elif champion.version == candidate.version:
        promoted, reason, champion_L = False, "already the champion", candidate_L
    elif champion.tags.get("gesturebot.method") != candidate.tags.get("gesturebot.method"):
        promoted = force
        reason = (f"champion v{champion.version} uses method "
                  f"{champion.tags.get('gesturebot.method')!r}, the candidate "
                  f"{candidate.tags.get('gesturebot.method')!r}: not comparable on one test set"
                  + ("; promoted because force=True" if force else "; kept the champion"))
    else:
        same_set = champion.tags.get(TEST_FINGERPRINT) == candidate.tags[TEST_FINGERPRINT]
        champion_L = (float(champion.tags[TEST_L]) if same_set and TEST_L in champion.tags
                      else _test_L_on_candidate_set(settings, champion, candidate))
        wins = candidate_L < champion_L
        promoted = wins or force
        where = "recorded" if same_set else "re-scored on the candidate's test set"
        reason = (f"candidate L {candidate_L:.4f} vs champion v{champion.version} L "
                  f"{champion_L:.4f} ({where}): " + ("better" if wins else "not better")
                  + ("; promoted because force=True" if force and not wins else ""))
    if promoted:
        client.set_registered_model_alias(name, CHAMPION, version)
    client.set_model_version_tag(name, version, "gesturebot.promotion", reason[:5000])
    log.info("%s v%s: %s (%s)", name, version, "promoted" if promoted else "not promoted",
             reason)
    return PromotionResult(name, str(version), promoted, reason, candidate_L,
                           None if champion is None else str(champion.version), champion_L)


@task(name="promote_champion", retry_condition_fn=transient_only,
      retries=2, retry_delay_seconds=[1, 5])
def promote_champion(settings: Settings, name: str, version: str,
                     force: bool = False) -> PromotionResult:
    """Move the `champion` alias to `version` only if it wins on the same test set."""
    from prefect import get_run_logger

    result = promote(settings, name, version, force=force)
    get_run_logger().info("%s v%s %s: %s", name, version,
                          "is the new champion" if result.promoted else "not promoted",
                          result.reason)
    return result
