"""Acceptance on real services: `prefect server start`, a process worker, `prefect deploy`,
`prefect deployment run build-dataset/synth --watch` on a tiny Synth Show, a rerun that is all
cache hits, a worker killed mid-build, and the retrain schedule in `prefect deployment inspect`.

One server for the module (~25 s to start); every flow run happens in a worker subprocess.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from storage_schemas import TABLES, io
from storage_schemas.core.settings import Settings
from tests.flows.conftest import REPO_ROOT, PrefectServer, stop, tiny_manifest

pytestmark = pytest.mark.slow

POOL = "gesturebot"
CACHED_STAGES = ("decode_audio", "segment_speakers", "transcribe", "estimate_poses",
                 "normalize_poses", "train_word_vectors", "build_samples")


def _python(code: str, env: dict[str, str]) -> str:
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, env=env,
                            capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stderr[-3000:]
    return result.stdout


def task_run_states(flow_run_id: str, env: dict[str, str]) -> list[tuple[str, str]]:
    """(task name, state name) of every task run of a flow run, from the server."""
    code = f"""
import json
from prefect.client.orchestration import get_client
from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterId
with get_client(sync_client=True) as client:
    runs = client.read_task_runs(flow_run_filter=FlowRunFilter(id=FlowRunFilterId(
        any_=["{flow_run_id}"])))
    print(json.dumps([(r.name, r.state.name) for r in runs]))
"""
    return [tuple(x) for x in json.loads(_python(code, env).strip().splitlines()[-1])]


def _flow_run_name(flow_run_id: str, env: dict[str, str]) -> str:
    code = f"""
from prefect.client.orchestration import get_client
with get_client(sync_client=True) as client:
    print(client.read_flow_run("{flow_run_id}").name)
"""
    return _python(code, env).strip().splitlines()[-1]


@pytest.fixture(scope="module")
def deployed(prefect_server: PrefectServer, tmp_path_factory: pytest.TempPathFactory
             ) -> Iterator[tuple[dict[str, str], Settings, Path]]:
    """Work pool + deployments registered; a worker environment on a fresh data root."""
    root = tmp_path_factory.mktemp("deployed")
    settings = Settings(data_root=str(root / "data"))
    manifest = tiny_manifest(root / "tiny.toml", episodes=1)
    env = {**prefect_server.env, "GESTUREBOT_DATA": settings.data_root,
           "PREFECT_RESULTS_LOCAL_STORAGE_PATH": f"{settings.data_root}/prefect-results"}
    # The README's order: deploy before any worker ever ran; the pool does not exist yet.
    assert prefect_server.cli("work-pool", "inspect", POOL, env=env, check=False).returncode != 0
    for attempt in ("created", "exists"):  # idempotent: a second deploy changes nothing
        result = subprocess.run([sys.executable, "-m", "flows.services", "deploy"],
                                cwd=REPO_ROOT, env=env, capture_output=True, text=True,
                                timeout=300, check=False)
        assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
        assert f"work pool '{POOL}': {attempt}" in result.stdout
    yield env, settings, manifest


def test_deployments_hold_no_path_of_the_deploying_machine(
        prefect_server: PrefectServer, deployed) -> None:
    env, _, _ = deployed
    code = """
import json
from prefect.client.orchestration import get_client
with get_client(sync_client=True) as client:
    d = client.read_deployment_by_name("build-dataset/synth")
    print(json.dumps({"entrypoint": d.entrypoint, "pull": d.pull_steps, "path": d.path}))
"""
    deployment = json.loads(_python(code, env).strip().splitlines()[-1])
    assert deployment["entrypoint"] == "flows.build_dataset.build_dataset"
    assert deployment["pull"] == [{"flows.deployment_steps.use_installed_project": {}}]
    assert str(REPO_ROOT) not in json.dumps(deployment)


def run_deployment(server: PrefectServer, env: dict[str, str], manifest: Path,
                   log: Path, data_root: Path | None = None) -> tuple[str, str]:
    """Start a worker, `prefect deployment run build-dataset/synth --watch`; (state, run id)."""
    worker = server.start_worker(POOL, env, log)
    extra = ["--param", f"data_root={data_root}"] if data_root else []
    try:
        result = server.cli("deployment", "run", "build-dataset/synth", "--watch",
                            "--param", f"manifest={manifest}", *extra, env=env, timeout=900,
                            check=False)
    finally:
        stop(worker)
    output = result.stdout + result.stderr
    run_id = re.search(r"UUID:\s*([0-9a-f-]{36})", output)
    assert run_id, output[-3000:]
    state = re.search(r"Flow run finished successfully in '(\w+)'", output)
    return (state.group(1) if state else "Failed:\n" + output[-3000:]), run_id.group(1)


def assert_tables_clean(settings: Settings) -> None:
    """Every primary key unique, and no temporary file left in any partition."""
    for name, spec in TABLES.items():
        frame = io.read(name, settings)
        if frame.height:
            assert not frame.select(spec.primary_key).is_duplicated().any(), name
    leftovers = [p for p in Path(settings.data_root, "tables").rglob("*")
                 if p.name.startswith(".tmp-")]
    assert leftovers == []


def test_deployment_run_builds_the_tables_and_a_rerun_is_all_cache_hits(
        prefect_server: PrefectServer, deployed, tmp_path: Path) -> None:
    env, settings, manifest = deployed
    state, first = run_deployment(prefect_server, env, manifest, tmp_path / "worker1.log")
    assert state == "Completed", state
    counts = {name: io.read(name, settings, show="tiny").height
              for name in ("videos", "clips", "words", "poses")}
    assert all(n > 0 for n in counts.values()), counts
    assert_tables_clean(settings)

    state, second = run_deployment(prefect_server, env, manifest, tmp_path / "worker2.log")
    assert state == "Completed", state
    states = task_run_states(second, env)
    # Stages with a cache policy; download/list_sources/write_videos/render_synth_episode check
    # their files themselves on every run (by design: a deleted file must be fetched again).
    stage_runs = [(name, s) for name, s in states if name.startswith(CACHED_STAGES)]
    assert {name.split("[")[0] for name, _ in stage_runs} == set(CACHED_STAGES)
    assert all(s == "Cached" for _, s in stage_runs), stage_runs
    # Runs are named after what they work on: the show and the video.
    names = {name for name, _ in states}
    assert "estimate_poses[tiny/tiny-7-e000]" in names, names
    assert "build_samples[tiny]" in names, names
    assert "download[tiny/tiny-7-e000]" in names, names
    assert _flow_run_name(second, env).startswith("tiny-"), _flow_run_name(second, env)
    assert {name: io.read(name, settings, show="tiny").height for name in counts} == counts


def test_retrain_schedule_is_visible_in_deployment_inspect(prefect_server: PrefectServer,
                                                           deployed) -> None:
    env, _, _ = deployed
    output = prefect_server.cli("deployment", "inspect", "retrain/weekly", env=env).stdout
    assert "'cron': '0 3 * * 0'" in output
    assert "'active': True" in output


def test_a_worker_killed_mid_build_then_rerun_completes_cleanly(
        prefect_server: PrefectServer, deployed, tmp_path: Path) -> None:
    env, settings, manifest = deployed
    # A fresh data root so the build has real work to do when the worker dies. It is given as
    # the run's `data_root` parameter (the worker's environment keeps its own data root):
    # tables, media and Prefect's results and cache records must all follow the parameter.
    root = tmp_path / "data"
    killed = Settings(data_root=str(root))
    worker = prefect_server.start_worker(POOL, env, tmp_path / "killed.log")
    try:
        prefect_server.cli("deployment", "run", "build-dataset/synth", "--param",
                           f"manifest={manifest}", "--param", f"data_root={root}", env=env)
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline and not io.partitions("clips", killed):
            assert worker.poll() is None, (tmp_path / "killed.log").read_text()[-3000:]
            time.sleep(0.5)
        assert io.partitions("clips", killed), "the build never reached the clips stage"
    finally:
        # SIGKILL the worker's whole session: the flow-run subprocess dies with it, mid-stage.
        import os
        import signal

        os.killpg(worker.pid, signal.SIGKILL)
        worker.wait(10)
    state, _ = run_deployment(prefect_server, env, manifest, tmp_path / "rerun.log", root)
    assert state == "Completed", state
    assert_tables_clean(killed)
    assert io.read("poses", killed, show="tiny").height > 0
    assert io.read("poses", killed).select("clip_id", "role", "frame").is_unique().all()
    # Before, they went to the worker's PREFECT_RESULTS_LOCAL_STORAGE_PATH, not here.
    results = root / "prefect-results"
    assert results.is_dir() and any(results.iterdir()), "results did not follow data_root"
