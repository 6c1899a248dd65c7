"""Fast checks of the orchestration definitions: deployments file, demo settings, services."""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest
import yaml

from flows.demo import DemoConfig, write_manifest
from flows.services import PREFECT_FILE, service_env
from storage_schemas.core.errors import ConfigError
from storage_schemas.core.settings import Settings
from tasks.core.splits import split_of
from tasks.sources.manifest import ShowManifest
from tests.flows.conftest import REPO_ROOT

DEPLOYMENTS = yaml.safe_load(PREFECT_FILE.read_text())["deployments"]


def _flow(entrypoint: str):
    """A module-path entrypoint (`flows.train.train`): portable, no file path of any machine."""
    assert ":" not in entrypoint and "/" not in entrypoint, entrypoint
    module, name = entrypoint.rsplit(".", 1)
    return getattr(importlib.import_module(module), name)


def test_every_example_show_has_a_build_deployment_with_its_manifest() -> None:
    shows = {p.stem for p in (REPO_ROOT / "infra" / "shows").glob("*.toml")}
    builds = {d["name"]: d for d in DEPLOYMENTS
              if d["entrypoint"] == "flows.build_dataset.build_dataset"}
    assert set(builds) == shows >= {"ellen", "fallon", "synth"}
    for name, deployment in builds.items():
        manifest = REPO_ROOT / deployment["parameters"]["manifest"]
        # the manifest parses (the host recordings of real shows are the user's to make)
        assert ShowManifest.load(manifest, check_files=False).name
        assert deployment["work_pool"]["name"] == "gesturebot", name


def test_every_entrypoint_is_a_flow_and_retrain_is_scheduled() -> None:
    names = {_flow(d["entrypoint"]).name for d in DEPLOYMENTS}
    assert names == {"build-dataset", "train", "evaluate", "synthesize", "retrain"}
    (retrain,) = [d for d in DEPLOYMENTS if d["entrypoint"].endswith(".retrain")]
    assert retrain["schedules"][0]["cron"] == "0 3 * * 0"


def test_demo_config_from_env_and_its_manifest(tmp_path: Path) -> None:
    config = DemoConfig.from_env({"GESTUREBOT_DEMO_EPISODES": "3",
                                  "GESTUREBOT_DEMO_EPISODE_S": "12"})
    assert (config.rendered_episodes, config.episode_s) == (3, 12.0)
    manifest = ShowManifest.load(write_manifest(config, Settings(data_root=str(tmp_path))))
    source, *broadcast = manifest.sources  # the plain episodes first (tests/flows/test_demo.py)
    assert len(broadcast) == 3
    assert source.options == {"episodes": 3, "seed": 0, "min_duration_s": 12.0,
                              "max_duration_s": 18.0}
    with pytest.raises(ConfigError, match="take numbers"):
        DemoConfig.from_env({"GESTUREBOT_DEMO_EPOCHS": "many"})
    with pytest.raises(ConfigError, match="episodes must be >= 1"):
        DemoConfig(rendered_episodes=0)


def test_default_demo_has_videos_in_every_split() -> None:
    config = DemoConfig()
    fast = config.fast_show()
    ids = [fast.video_id(i) for i in range(fast.n_episodes)]
    ids += [f"synth-{config.seed}-e{i:03d}" for i in range(config.rendered_episodes)]
    assert {"train", "val", "test"} == {split_of(v) for v in ids}


def test_service_env_is_offline_and_local(monkeypatch: pytest.MonkeyPatch,
                                          tmp_path: Path) -> None:
    monkeypatch.delenv("PREFECT_API_URL", raising=False)
    monkeypatch.setenv("GESTUREBOT_DATA", str(tmp_path))
    env = service_env()
    assert env["PREFECT_API_URL"] == "http://127.0.0.1:4200/api"
    assert env["PREFECT_RESULTS_LOCAL_STORAGE_PATH"] == f"{tmp_path}/prefect-results"
    assert env["MLFLOW_SERVER_ENABLE_JOB_EXECUTION"] == "false"


def test_demo_prints_fgd_beside_the_baselines_and_result_lines(
        monkeypatch: pytest.MonkeyPatch) -> None:
    from rich.console import Console

    from flows import console as cli_console
    from flows.demo import print_distribution

    recorded = Console(record=True, width=200)
    monkeypatch.setattr(cli_console, "out", recorded)  # everything the CLI prints goes there
    metrics = {"test_L": 1.5, "test_L_mean_pose": 1.8, "test_fgd": 2.0, "test_fgd_mean_pose": 9.0,
               "test_diversity": 0.8, "test_diversity_ground_truth": 1.1,
               "test_speed_mean": 0.3, "test_speed_mean_ground_truth": 0.4}
    print_distribution("gesturebot-speaking", metrics)
    text = recorded.export_text()
    assert "FGD 2.000 (baselines: mean pose 9.000)" in text
    assert "RESULT speaking_test_fgd=2.0000" in text
    assert "RESULT speaking_test_L_mean_pose=1.8000" in text
    quiet = Console(record=True)
    monkeypatch.setattr(cli_console, "out", quiet)
    print_distribution("gesturebot-speaking", {"test_L": 1.5})  # an older evaluation
    assert quiet.export_text() == ""


def test_demo_prints_gesture_event_recall_beside_the_baselines_and_the_truth(
        monkeypatch: pytest.MonkeyPatch) -> None:
    from rich.console import Console

    from flows import console as cli_console
    from flows.demo import print_events

    recorded = Console(record=True, width=250)
    monkeypatch.setattr(cli_console, "out", recorded)
    metrics = {"test_event_recall": 0.5, "test_event_precision": 0.75, "test_event_timing_s": 0.1,
               "test_event_recall_mean_pose": 0.0, "test_event_recall_ground_truth": 0.9,
               "test_event_precision_ground_truth": 0.95, "test_event_timing_s_ground_truth": 0.02}
    print_events("gesturebot-speaking", metrics)
    text = recorded.export_text()
    assert "gesture events (recall / precision / timing, within 0.4 s): 0.500 / 0.750 / 0.100 s" \
        in text
    assert "mean pose 0.000 / - / -;" in text  # no detections: no precision, no timing
    assert "ground truth 0.900 / 0.950 / 0.020 s" in text
    assert "RESULT speaking_test_event_recall=0.5000" in text
    assert "RESULT speaking_test_event_recall_ground_truth=0.9000" in text
    quiet = Console(record=True)
    monkeypatch.setattr(cli_console, "out", quiet)
    print_events("gesturebot-speaking", {"test_L": 1.5})  # a show without recorded events
    assert quiet.export_text() == ""


def test_train_evaluate_and_retrain_deployments_train_with_their_manifests_settings() -> None:
    from tasks.sources.build_config import RECOMMENDED_TRAIN
    from tasks.sources.plan import training_settings

    learning = [d for d in DEPLOYMENTS if d["entrypoint"] in (
        "flows.train.train", "flows.evaluate.evaluate", "flows.retrain.retrain")]
    assert len(learning) == 3
    for deployment in learning:
        manifest = deployment["parameters"]["manifest"]
        chosen = training_settings.fn(None, str(REPO_ROOT / manifest))
        shown = ShowManifest.load(REPO_ROOT / manifest, check_files=False)
        assert (chosen.show, chosen.config) == (shown.name, shown.config.train)
        assert chosen.config.learning_rate == RECOMMENDED_TRAIN.learning_rate


def test_training_settings_come_from_the_manifest_with_overrides(tmp_path: Path) -> None:
    from tasks.sources.build_config import RECOMMENDED_TRAIN
    from tasks.sources.plan import training_settings

    manifest = tmp_path / "show.toml"
    manifest.write_text((REPO_ROOT / "infra" / "shows" / "synth.toml").read_text()
                        + "\n[train]\nmax_epochs = 12\n")
    chosen = training_settings.fn(None, str(manifest), ["train.learning_rate=0.005"])
    assert chosen.show == "synth"
    assert (chosen.config.max_epochs, chosen.config.learning_rate) == (12, 0.005)
    assert training_settings.fn("synth", None).config == RECOMMENDED_TRAIN
    with pytest.raises(ConfigError, match="does not match manifest"):
        training_settings.fn("other", str(manifest))
    with pytest.raises(ConfigError, match="give the show's manifest too"):
        training_settings.fn("synth", None, ["train.max_epochs=3"])
    with pytest.raises(ConfigError, match=r"\[train\] max_epochs='x'"):
        training_settings.fn(None, str(manifest), ["train.max_epochs=x"])


def test_cli_train_reads_the_manifest_and_refuses_a_bad_override_before_any_run(
        tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    root = tmp_path / "never-made"
    env = {**os.environ, "GESTUREBOT_DATA": str(root)}
    synth = str(REPO_ROOT / "infra" / "shows" / "synth.toml")
    for command, message in [
        (["train", "--manifest", synth, "--set", "train.max_epochs=x"],
         "--set [train] max_epochs='x': must be a whole number"),
        (["evaluate", "other", "--manifest", synth], "does not match manifest"),
        (["train"], "give the show to train"),
    ]:
        done = subprocess.run([sys.executable, "-m", "flows.cli", *command], cwd=REPO_ROOT,
                              env=env, capture_output=True, text=True, timeout=300)
        assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr[-2000:]
        assert message in done.stderr, done.stderr[-2000:]
    assert not root.exists()
