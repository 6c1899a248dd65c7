"""`gesturebot build | train | evaluate | retrain | demo`: a flow in this process (no worker).

Prefect runs the flow against `PREFECT_API_URL` when it is set (the local server: the run shows
in its UI) and an ephemeral API otherwise. `--task-runner dask` runs the tasks on a Dask
LocalCluster (or on `--dask-address`), with the same caches.
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Any

import typer

from flows import console


class TaskRunnerKind(StrEnum):
    threads = "threads"
    dask = "dask"


RUNNER_OPTION = typer.Option(TaskRunnerKind.threads, "--task-runner",
                             help="threads (one process) or dask (prefect-dask)")
ADDRESS_OPTION = typer.Option(None, "--dask-address",
                              help="existing Dask scheduler, e.g. tcp://10.0.0.5:8786")
WORKERS_OPTION = typer.Option(2, "--workers", help="threads, or LocalCluster worker processes")


def _runner(kind: TaskRunnerKind, address: str | None, workers: int):  # noqa: ANN202
    from flows.runtime import RunnerConfig  # imports Prefect: only for pipeline commands

    return RunnerConfig(kind=kind.value, address=address, workers=workers)


def _report(state) -> None:  # noqa: ANN001 - a Prefect State
    if state.is_completed():
        console.say((state.name, "green"))
        return
    console.error(f"{state.name}: {state.message}")
    raise typer.Exit(code=1)


def build(
    manifest: Path = typer.Argument(..., help="show manifest, e.g. infra/shows/synth.toml"),
    task_runner: TaskRunnerKind = RUNNER_OPTION,
    dask_address: str | None = ADDRESS_OPTION,
    workers: int = WORKERS_OPTION,
    set_: list[str] = typer.Option(
        [], "--set", help="override a manifest setting: --set pose.workers=1 (repeatable)"),
    print_config: bool = typer.Option(
        False, "--print-config", help="print every stage setting of this build and stop"),
) -> None:
    """Run the build-dataset flow for one show manifest."""
    from tasks.sources.manifest import ShowManifest

    # A broken manifest or --set is one clear error now, before any Prefect or network start.
    show = ShowManifest.load(manifest, overrides=set_)
    if print_config:
        console.say(f"# gesturebot build config of show {show.name!r}: {show.path}"
                    + (f" with --set {' '.join(set_)}" if set_ else "")
                    + "\n# (the manifest's sections over the defaults; a manifest takes any "
                    "of these)\n")
        console.say(show.config.to_toml())
        return
    from flows.build_dataset import build_dataset
    from flows.runtime import resolve_settings, run_flow
    from flows.supervision import interruptible

    settings = resolve_settings()
    with interruptible():
        state = run_flow(build_dataset, settings, _runner(task_runner, dask_address, workers),
                         manifest=str(manifest), overrides=list(set_))
    _report(state)


SHOW_ARGUMENT = typer.Argument(
    None, help="show name (the `show` partition of the tables); or give --manifest")
MANIFEST_OPTION = typer.Option(
    None, "--manifest", help="the show's manifest: its show and its [train] settings")
SET_OPTION = typer.Option(
    [], "--set", help="override a manifest setting: --set train.max_epochs=50 (repeatable)")


METHOD_OPTION = typer.Option(["vector"], help="normalisation method(s)")
TARGET_OPTION = typer.Option("both", help="host | guest | both")


def _run(flow: Any, runner: Any, **parameters: Any) -> None:
    """Run one flow from the CLI: Ctrl-C stops it cleanly (exit 130), then its summary."""
    from flows.runtime import resolve_settings, run_flow
    from flows.supervision import interruptible

    settings = resolve_settings()
    with interruptible():
        state = run_flow(flow, settings, runner, **parameters)
    _report(state)


def _training(show: str | None, manifest: Path | None, set_: list[str]) -> dict[str, object]:
    """The flow parameters naming the show and its training settings (checked here first)."""
    from tasks.sources.plan import training_settings

    # A bad manifest or --set is one clear error now, before any Prefect start.
    training_settings.fn(show, str(manifest) if manifest else None, set_)
    return {"show": show, "manifest": str(manifest) if manifest else None,
            "overrides": list(set_)}


def train(
    show: str | None = SHOW_ARGUMENT,
    manifest: Path | None = MANIFEST_OPTION,
    set_: list[str] = SET_OPTION,
    method: list[str] = METHOD_OPTION,
    learning_target: str = TARGET_OPTION,
    task_runner: TaskRunnerKind = RUNNER_OPTION,
    dask_address: str | None = ADDRESS_OPTION,
    workers: int = WORKERS_OPTION,
) -> None:
    """Run the train flow: listening and speaking models for one show.

    With --manifest, the training settings are the manifest's [train] section (the same as
    `retrain` uses), with --set overrides; without one, the README's recommended settings.
    """
    from flows.train import train as train_flow

    _run(train_flow, _runner(task_runner, dask_address, workers),
         **_training(show, manifest, set_), methods=tuple(method), learning_target=learning_target)


def evaluate(
    show: str | None = SHOW_ARGUMENT,
    manifest: Path | None = MANIFEST_OPTION,
    set_: list[str] = SET_OPTION,
    method: list[str] = METHOD_OPTION,
    learning_target: str = TARGET_OPTION,
    task_runner: TaskRunnerKind = RUNNER_OPTION,
    dask_address: str | None = ADDRESS_OPTION,
    workers: int = WORKERS_OPTION,
) -> None:
    """Run the evaluate flow: test-split scores beside the baselines, the paper's Tables I-IV.

    Models already trained with these settings are reused (training is cached); missing ones
    are trained first. With --manifest, the settings are the manifest's [train], as for `train`.
    """
    from flows.evaluate import evaluate as evaluate_flow

    _run(evaluate_flow, _runner(task_runner, dask_address, workers),
         **_training(show, manifest, set_), methods=tuple(method), learning_target=learning_target)


def retrain(
    manifest: Path = typer.Argument(..., help="show manifest, e.g. infra/shows/synth.toml"),
    method: list[str] = METHOD_OPTION,
    learning_target: str = TARGET_OPTION,
    task_runner: TaskRunnerKind = RUNNER_OPTION,
    dask_address: str | None = ADDRESS_OPTION,
    workers: int = WORKERS_OPTION,
) -> None:
    """Run the retrain flow: incremental build, train, evaluate, promote only models that win."""
    from flows.retrain import retrain as retrain_flow

    _run(retrain_flow, _runner(task_runner, dask_address, workers), manifest=str(manifest),
         methods=tuple(method), learning_target=learning_target)


def demo() -> None:
    """The end-to-end demo on a generated Synth Show (same as `make demo`)."""
    from flows.demo import main

    main()


def register(app: typer.Typer) -> None:
    """Add the pipeline commands to the `gesturebot` CLI."""
    for command in (build, train, evaluate, retrain, demo):
        app.command()(command)
