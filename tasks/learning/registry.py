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

The gate (`ChampionGate`) declares one primary metric, L (eq. 4, the default) or FGD (the
Fréchet Gesture Distance, models/distribution.py), which must be lower than the champion's, and
guards that must hold as well: the candidate beats the mean-pose baseline on its own test set
in L (and, when asked, in FGD: a model no better than standing still must not drive a robot),
and the metric that is not
primary may be at most `max_secondary_ratio` times the champion's on the same test set (a
lower L bought with a collapsed, motionless output is refused); on a show that records its
gesture events, the candidate's event recall may be at most `max_event_recall_drop` below the
champion's (same test set, same detector).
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
from storage_schemas.core.vocab import KINDS, LISTENING, SPEAKING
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
TEST_FGD = "gesturebot.test_fgd"
TEST_FGD_MEAN_POSE = "gesturebot.test_fgd_mean_pose"
FGD_KEY = "gesturebot.fgd_key"  # the autoencoder that measured TEST_FGD
TEST_EVENT_RECALL = "gesturebot.test_event_recall"  # gesture-event recall (shows with events)
EVENT_DETECTOR_KEY = "gesturebot.event_detector_key"  # the detector that measured it
PRIMARY_TAGS = {"L": TEST_L, "fgd": TEST_FGD}
MEAN_POSE_TAGS = {TEST_L: TEST_L_MEAN_POSE, TEST_FGD: TEST_FGD_MEAN_POSE}


@dataclass(frozen=True)
class ChampionGate:
    """What a candidate needs to become the champion (see the module docstring)."""

    primary: str = "L"  # "L" | "fgd": lower than the champion's on the same test set
    # Guards on the candidate's own test set: metric < ratio x the mean pose's (None: off).
    max_L_vs_mean_pose: float | None = 1.0
    # Off by default: on a show where the truth barely moves (a calm listener) the mean pose
    # can sit closer to the truth's feature distribution than any moving model.
    max_fgd_vs_mean_pose: float | None = None
    # The metric that is not primary, against the champion on the same test set (None: off).
    max_secondary_ratio: float | None = 1.1
    # Gesture events (a show that records them, tasks/learning/gesture_events.py): the
    # candidate's event recall may be at most this much below the champion's, measured on the
    # same test set by the same detector (None: off). A lower L that loses the gestures (a
    # smoother, calmer output) is refused.
    max_event_recall_drop: float | None = 0.05

    def __post_init__(self) -> None:
        if self.primary not in PRIMARY_TAGS:
            raise ConfigError(f"ChampionGate.primary {self.primary!r} is unknown: use one of "
                              f"{sorted(PRIMARY_TAGS)}")
        for name in ("max_L_vs_mean_pose", "max_fgd_vs_mean_pose", "max_secondary_ratio"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ConfigError(f"ChampionGate.{name} must be > 0 or None, got {value}")
        drop = self.max_event_recall_drop
        if drop is not None and not 0 <= drop < 1:
            raise ConfigError(f"ChampionGate.max_event_recall_drop must be in [0, 1) or None, "
                              f"got {drop}")

    @property
    def secondary(self) -> str:
        return "fgd" if self.primary == "L" else "L"


def model_name(kind: str) -> str:
    try:
        return MODEL_NAMES[kind]
    except KeyError:
        raise ConfigError(f"no registered model for kind {kind!r}: use one of "
                          f"{sorted(MODEL_NAMES)}") from None


REGISTERED_DESCRIPTIONS = {
    SPEAKING: "gesturebot speaking models (Hua et al., paper V): the robot's words -> its body "
              "motion and a Pepper timeline. The `champion` alias is the best on the test set.",
    LISTENING: "gesturebot listening models (Hua et al., paper V): the human's words and motion "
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
                       test_L: float, test_L_mean_pose: float, test_fgd: float | None = None,
                       test_fgd_mean_pose: float | None = None, fgd_key: str | None = None,
                       test_event_recall: float | None = None,
                       event_detector_key: str | None = None) -> None:
    """Tag a version with its test L (and FGD, event recall) and which test set it was
    measured on."""
    client = mlflow_store.client(settings)
    values = {TEST_FINGERPRINT: test_fingerprint, TEST_L: repr(test_L),
              TEST_L_MEAN_POSE: repr(test_L_mean_pose)}
    if test_fgd is not None and test_fgd_mean_pose is not None:
        values |= {TEST_FGD: repr(test_fgd), TEST_FGD_MEAN_POSE: repr(test_fgd_mean_pose)}
    if fgd_key:
        values[FGD_KEY] = fgd_key
    if test_event_recall is not None and event_detector_key:
        values |= {TEST_EVENT_RECALL: repr(test_event_recall),
                   EVENT_DETECTOR_KEY: event_detector_key}
    for key, value in values.items():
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
    primary: str = "L"  # the gate's primary metric
    failed_guards: tuple[str, ...] = ()


def _champion(client, name: str) -> ModelVersion | None:
    try:
        return client.get_model_version_by_alias(name, CHAMPION)
    except MlflowException:
        return None


def _scores_on_candidate_set(settings: Settings, champion: ModelVersion,
                             candidate: ModelVersion, with_fgd: bool) -> dict[str, float]:
    """L (and FGD) of the champion model on the candidate's test set (reloaded and checked)."""
    from models.distribution import frechet_distance, gaussian_statistics
    from models.fgd import features
    from tasks.learning.fgd import load_autoencoder

    tags = candidate.tags
    mlflow_store.configure(settings)
    model = served_model.load_network(f"models:/{champion.name}/{champion.version}")
    test_set = load_samples(settings, tags["gesturebot.show"], tags["gesturebot.kind"],
                            tags["gesturebot.method"], tags["gesturebot.learning_target"],
                            prosody=getattr(model.config, "prosody", False))["test"]
    if test_set.fingerprint() != tags[TEST_FINGERPRINT]:
        raise InputError(
            f"{candidate.name} version {candidate.version}: its test samples changed since it "
            "was evaluated; evaluate it again (evaluate_model) before promoting")
    pred = predict_all(model, test_set)
    scores = {TEST_L: score(pred, test_set.target_steps, test_set.step_mask, N_KEYPOINTS).L}
    if with_fgd and FGD_KEY in tags:
        autoencoder = load_autoencoder(settings, tags[FGD_KEY])
        truth = features(autoencoder, test_set.target_steps, test_set.step_mask)
        scores[TEST_FGD] = frechet_distance(
            *gaussian_statistics(truth),
            *gaussian_statistics(features(autoencoder, pred, test_set.step_mask)))
    return scores


def _recorded(version: ModelVersion, tag: str) -> float | None:
    return float(version.tags[tag]) if tag in version.tags else None


def _baseline_guards(candidate: ModelVersion, gate: ChampionGate) -> list[str]:
    """The mean-pose guards the candidate fails on its own test set."""
    failed = []
    for tag, ratio, label in ((TEST_L, gate.max_L_vs_mean_pose, "L"),
                              (TEST_FGD, gate.max_fgd_vs_mean_pose, "FGD")):
        value, baseline = _recorded(candidate, tag), _recorded(candidate, MEAN_POSE_TAGS[tag])
        if ratio is None or value is None or baseline is None:
            continue  # versions evaluated before FGD existed carry no FGD tags
        if not value < ratio * baseline:
            failed.append(f"{label} {value:.4f} not below {ratio:g} x the mean pose's "
                          f"{baseline:.4f}")
    return failed


def _event_guard(candidate: ModelVersion, champion: ModelVersion,
                 gate: ChampionGate) -> tuple[list[str], str]:
    """(failed guard, note for the reason): the candidate's gesture-event recall against the
    champion's, when both were measured on the same test set by the same detector."""
    if gate.max_event_recall_drop is None:
        return [], ""
    ours, theirs = (_recorded(v, TEST_EVENT_RECALL) for v in (candidate, champion))
    if ours is None or theirs is None:
        return [], ""  # a show without recorded gesture events, or versions from before
    same = (candidate.tags.get(TEST_FINGERPRINT) == champion.tags.get(TEST_FINGERPRINT)
            and candidate.tags.get(EVENT_DETECTOR_KEY) == champion.tags.get(EVENT_DETECTOR_KEY))
    if not same:
        return [], "; event-recall guard not applied (measured on another test set or detector)"
    if ours < theirs - gate.max_event_recall_drop:
        return [f"event recall {ours:.3f} more than {gate.max_event_recall_drop:g} below the "
                f"champion's {theirs:.3f}"], ""
    return [], ""


def promote(settings: Settings, name: str, version: str, *, force: bool = False,
            gate: ChampionGate | None = None) -> PromotionResult:
    """Move `champion` to `version` if it passes the gate against the current champion."""
    gate = gate or ChampionGate()
    client = mlflow_store.client(settings)
    candidate = client.get_model_version(name, version)
    primary_tag, secondary_tag = PRIMARY_TAGS[gate.primary], PRIMARY_TAGS[gate.secondary]
    if primary_tag not in candidate.tags or TEST_FINGERPRINT not in candidate.tags:
        raise InputError(f"{name} version {version} has no test {gate.primary}: evaluate it "
                         "first (evaluate_model) so it can be compared with the champion")
    candidate_L = float(candidate.tags[TEST_L])
    candidate_value = float(candidate.tags[primary_tag])
    failed = _baseline_guards(candidate, gate)
    champion = _champion(client, name)
    champion_L: float | None = None
    wins = False
    if champion is None:
        wins, reason = True, "no champion yet"
    elif champion.version == candidate.version:
        reason, champion_L = "already the champion", candidate_L
        failed = []
    elif champion.tags.get("gesturebot.method") != candidate.tags.get("gesturebot.method"):
        reason = (f"champion v{champion.version} uses method "
                  f"{champion.tags.get('gesturebot.method')!r}, the candidate "
                  f"{candidate.tags.get('gesturebot.method')!r}: not comparable on one test set")
    else:
        same_set = champion.tags.get(TEST_FINGERPRINT) == candidate.tags[TEST_FINGERPRINT]
        needed = (primary_tag, secondary_tag) if gate.max_secondary_ratio else (primary_tag,)
        theirs = {tag: _recorded(champion, tag) for tag in needed} if same_set else {}
        if not same_set or any(v is None for v in theirs.values()):
            theirs = _scores_on_candidate_set(settings, champion, candidate,
                                              with_fgd=TEST_FGD in needed)
        champion_L = theirs.get(TEST_L)
        champion_value = theirs.get(primary_tag)
        wins = champion_value is None or candidate_value < champion_value
        where = "recorded" if same_set else "re-scored on the candidate's test set"
        shown = "nan" if champion_value is None else f"{champion_value:.4f}"
        reason = (f"candidate {gate.primary} {candidate_value:.4f} vs champion "
                  f"v{champion.version} {gate.primary} {shown} ({where}): "
                  + ("better" if wins else "not better"))
        ours, other = _recorded(candidate, secondary_tag), theirs.get(secondary_tag)
        if gate.max_secondary_ratio and ours is not None and other is not None \
                and not ours <= gate.max_secondary_ratio * other:
            failed.append(f"{gate.secondary} {ours:.4f} above {gate.max_secondary_ratio:g} x "
                          f"the champion's {other:.4f}")
        event_guard, note = _event_guard(candidate, champion, gate)
        failed += event_guard
        reason += note
    promoted = (wins and not failed) or (force and reason != "already the champion")
    if failed:
        reason += "; guard failed: " + "; ".join(failed)
    if promoted and (not wins or failed):
        reason += "; promoted because force=True"
    elif not promoted and reason.startswith("champion v"):
        reason += "; kept the champion"
    if promoted:
        client.set_registered_model_alias(name, CHAMPION, version)
    client.set_model_version_tag(name, version, "gesturebot.promotion", reason[:5000])
    log.info("%s v%s: %s (%s)", name, version, "promoted" if promoted else "not promoted",
             reason)
    return PromotionResult(name, str(version), promoted, reason, candidate_L,
                           None if champion is None else str(champion.version), champion_L,
                           gate.primary, tuple(failed))


@task(name="promote_champion", retry_condition_fn=transient_only,
      retries=2, retry_delay_seconds=[1, 5])
def promote_champion(settings: Settings, name: str, version: str, force: bool = False,
                     gate: ChampionGate | None = None) -> PromotionResult:
    """Move the `champion` alias to `version` only if it passes the gate (primary + guards)."""
    from prefect import get_run_logger

    result = promote(settings, name, version, force=force, gate=gate)
    get_run_logger().info("%s v%s %s: %s", name, version,
                          "is the new champion" if result.promoted else "not promoted",
                          result.reason)
    return result
