"""Where a flow run meets its environment: settings, Prefect result storage, the task runner.

This is the one place that maps the environment to concrete orchestration settings
(docs/architecture.md,
rule 4). The same flows run three ways, and all three go through here:

- `gesturebot build ...` / `python -m flows.demo`: `run_flow` sets the result storage under the
  data root for the duration of the run and swaps in the chosen task runner;
- a deployment run on a `process` worker: the worker is started by `python -m flows.services
  worker`, which exports `worker_env(settings)`, and the flows' default task runner comes from
  `GESTUREBOT_TASK_RUNNER` / `GESTUREBOT_DASK_ADDRESS` at import in the flow-run process;
- tests: `run_flow` with a `settings` fixture.

Task runners: `threads` (Prefect's ThreadPoolTaskRunner, the default) or `dask`
(prefect-dask's DaskTaskRunner on a `distributed.LocalCluster` bound to 127.0.0.1, or on an
existing scheduler when `address` is given). No scheduling code of ours.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from prefect.flows import Flow
from prefect.task_runners import TaskRunner, ThreadPoolTaskRunner

from storage_schemas import layout
from storage_schemas.core.errors import ConfigError
from storage_schemas.core.settings import OFFLINE_ENV, Settings, apply_offline_env, env

TASK_RUNNERS = ("threads", "dask")
DEFAULT_API_URL = "http://127.0.0.1:4200/api"


@dataclass(frozen=True)
class RunnerConfig:
    """Which task runner executes a flow's tasks.

    kind: "threads" (one process, a thread pool) or "dask" (prefect-dask).
    address: an existing Dask scheduler (``tcp://host:8786``); None starts a LocalCluster.
    workers: thread-pool size, or LocalCluster worker processes.
    threads_per_worker: threads in each LocalCluster worker (1: stages release the GIL rarely).
    """

    kind: str = "threads"
    address: str | None = None
    workers: int = 2
    threads_per_worker: int = 1

    def __post_init__(self) -> None:
        if self.kind not in TASK_RUNNERS:
            raise ConfigError(f"task runner {self.kind!r} is unknown: use one of {TASK_RUNNERS}")
        if self.workers < 1 or self.threads_per_worker < 1:
            raise ConfigError(f"task runner needs workers >= 1 and threads_per_worker >= 1, got "
                              f"{self.workers} and {self.threads_per_worker}")
        if self.address is not None and self.kind != "dask":
            raise ConfigError("a scheduler address needs --task-runner dask")

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> RunnerConfig:
        address = env("GESTUREBOT_DASK_ADDRESS", environ)
        workers = env("GESTUREBOT_WORKERS", environ) or "2"
        if not workers.isdigit():
            raise ConfigError(f"GESTUREBOT_WORKERS={workers!r}: write a whole number >= 1")
        return cls(
            kind=env("GESTUREBOT_TASK_RUNNER", environ) or ("dask" if address else "threads"),
            address=address,
            workers=int(workers),
        )


def make_task_runner(config: RunnerConfig) -> TaskRunner:
    """The Prefect task runner for `config`."""
    if config.kind == "threads":
        return ThreadPoolTaskRunner(max_workers=config.workers)
    import dask
    from prefect_dask import DaskTaskRunner  # imports distributed: only when asked for

    # Stages run process pools of their own (pose estimation, rendering); Dask's worker
    # processes are daemonic by default and daemonic processes may not have children. A
    # scheduler started elsewhere needs the same on its workers:
    # DASK_DISTRIBUTED__WORKER__DAEMON=False (infra/compose.yaml sets it).
    dask.config.set({"distributed.worker.daemon": False})
    if config.address:
        return DaskTaskRunner(address=config.address)
    return DaskTaskRunner(
        cluster_class="distributed.LocalCluster",
        # Loopback only, no dashboard port: the offline rule (docs/design.md) holds for Dask too.
        cluster_kwargs={
            "n_workers": config.workers,
            "threads_per_worker": config.threads_per_worker,
            "processes": True,
            "host": "127.0.0.1",
            "dashboard_address": None,
        },
    )


def default_task_runner() -> TaskRunner:
    """The task runner named by the environment (used on the flow decorators)."""
    return make_task_runner(RunnerConfig.from_env())


def resolve_settings(data_root: str | None = None) -> Settings:
    """Settings from the environment, with the data root overridden when a flow is given one."""
    apply_offline_env()
    settings = Settings.from_env(data_root=data_root)
    if settings.s3_endpoint_url and not settings.is_local:
        # Prefect's result storage on the object store (s3fs) reads the endpoint from the AWS
        # tools' variable: the same endpoint for this process's results and tables (the
        # settings' endpoint, GESTUREBOT_S3_ENDPOINT_URL winning over AWS_ENDPOINT_URL).
        os.environ["AWS_ENDPOINT_URL"] = settings.s3_endpoint_url
    return settings


def prefect_result_settings(settings: Settings) -> dict[Any, Any]:
    """Prefect settings that put persisted task results (and cache records) under the data root.

    An object-store root has none: `results_under_data_root` points the flow run there."""
    from prefect.settings import PREFECT_RESULTS_LOCAL_STORAGE_PATH

    if not settings.is_local:
        return {}
    return {PREFECT_RESULTS_LOCAL_STORAGE_PATH: layout.prefect_results_dir(settings)}


def worker_env(settings: Settings, environ: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment a worker (and every flow-run process it starts) needs."""
    env = dict(os.environ if environ is None else environ)
    for key, value in OFFLINE_ENV.items():
        env.setdefault(key, value)
    env.setdefault("PREFECT_API_URL", DEFAULT_API_URL)
    # MLFLOW_TRACKING_URI is left to the user: by default each flow run derives it from its
    # data root (sqlite:///<data root>/mlflow.db), also when a run is given another data_root.
    env["GESTUREBOT_DATA"] = settings.data_root
    if settings.is_local:
        env["PREFECT_RESULTS_LOCAL_STORAGE_PATH"] = layout.prefect_results_dir(settings)
    return env


@contextmanager
def flow_environment(settings: Settings) -> Iterator[None]:
    """Offline env + result storage under the data root, for flows called in this process."""
    from prefect.settings import temporary_settings

    apply_offline_env()
    with temporary_settings(prefect_result_settings(settings)):
        yield


def run_flow(flow: Flow[..., Any], settings: Settings, runner: RunnerConfig | None = None,
             **parameters: Any) -> Any:
    """Run `flow` in this process with its results under the data root and the chosen runner.

    Every gesturebot flow takes `data_root`; it is filled from `settings`. Returns the flow's
    final State (never raises on a failed run: callers report it).
    """
    from flows.supervision import prefect_api

    configured = flow.with_options(task_runner=make_task_runner(runner or RunnerConfig()))
    parameters.setdefault("data_root", settings.data_root)
    # No PREFECT_API_URL: a temporary API server that this process supervises (supervision.py).
    with flow_environment(settings), prefect_api():
        return configured(**parameters, return_state=True)


@contextmanager
def results_under_data_root(settings: Settings) -> Iterator[None]:
    """Task results and cache records of this flow run go under its data root.

    A deployment run takes `data_root` as a parameter, but Prefect fixes the run's result
    storage when the run starts, from the worker's environment. Inside this context the flow
    run's result store points at `<data root>/prefect-results` instead (a copy of Prefect's own
    context with only the storage changed, as Prefect's `model_copy` of contexts is meant for),
    so every task submitted here persists and finds its cache records beside the data they
    describe, whichever worker runs it.
    """
    from prefect.context import FlowRunContext
    from prefect.filesystems import LocalFileSystem, RemoteFileSystem

    context = FlowRunContext.get()
    target = layout.prefect_results_dir(settings)
    store = context.result_store if context is not None else None
    current = getattr(getattr(store, "result_storage", None), "basepath", None)
    if context is None or store is None or current == target:
        yield
        return
    # An object-store root: fsspec's filesystem for it (s3fs), the endpoint read where the
    # results are read or written (AWS_ENDPOINT_URL of that process: resolve_settings sets it
    # here, a worker's environment names its own), so every worker finds every record.
    # skip_instance_cache: fsspec would otherwise hand back an s3fs made earlier in this
    # process, with the endpoint of that moment.
    storage = (LocalFileSystem(basepath=target) if settings.is_local
               else RemoteFileSystem(basepath=target, settings={"skip_instance_cache": True}))
    moved = store.model_copy(update={"result_storage": storage, "metadata_storage": None})
    with context.model_copy(update={"result_store": moved}):
        yield
