"""Scaling of a build on Dask worker processes that share no local path (an s3:// data root).

Builds the same Synth Show (rendered episodes, every stage, real pose model) from scratch on a
cluster of 1 and of 2 `dask worker` processes, each with its own working directory and HOME,
against a moto S3 server on 127.0.0.1 (tests/flows/conftest.start_dask_nodes, the same cluster
as tests/flows/test_multinode.py), and prints

    RESULT multinode_build_1_worker_s=...
    RESULT multinode_build_2_workers_s=...
    RESULT multinode_scaling_efficiency=...   (t1 / (2 x t2); 1.0 = perfect, 0.5 = no gain)

Each episode renders as its own task, and each pose and render task sizes its process pool
automatically from its host's cores divided by the Dask task slots on that host
(tasks/core/pool_size.py), so that more Dask workers do not oversubscribe the cores;
`--pose-workers N` sets the pose pool instead. On one machine the 2 workers share its cores:
the efficiency measures the overheads of spreading a build (the object store, scheduling),
not a second machine's gain; >= 0.5 means 2 workers were not slower than 1.

    .venv/bin/python tests/benchmarks/bench_multinode.py [--episodes 2] [--seconds 10] [--order 2,1]
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))



def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--pose-workers", type=int, default=None)
    parser.add_argument("--order", default="1,2",
                        help="cluster sizes in the order they run (2,1: the larger first, to "
                             "see whether running first or second favours one)")
    args = parser.parse_args()
    order = [int(n) for n in args.order.split(",")]
    if sorted(order) != [1, 2]:
        raise SystemExit(f"--order {args.order}: write 1,2 or 2,1")
    print("load average at start (1, 5, 15 min): "
          + ", ".join(f"{x:.2f}" for x in os.getloadavg()), flush=True)

    import boto3
    from moto.server import ThreadedMotoServer
    from prefect.testing.utilities import prefect_test_harness

    from flows.build_dataset import build_dataset
    from flows.runtime import RunnerConfig, run_flow
    from storage_schemas.core.settings import Settings, apply_offline_env
    from tasks.sources.manifest import synth_manifest_text
    from tests.flows.conftest import start_dask_nodes, stop

    apply_offline_env()
    port = _free_port()
    moto = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    moto.start()
    endpoint = f"http://127.0.0.1:{port}"
    credentials = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing",
                   "AWS_DEFAULT_REGION": "us-east-1", "AWS_ENDPOINT_URL": endpoint,
                   "GESTUREBOT_S3_ENDPOINT_URL": endpoint}
    os.environ.update(credentials)
    boto3.client("s3").create_bucket(Bucket="bench")
    work = Path(tempfile.mkdtemp(prefix="bench-multinode-"))
    manifest = work / "scale.toml"
    manifest.write_text(synth_manifest_text("scale", "The Scaling Synth Show",
                                            episodes=args.episodes, seed=5,
                                            min_duration_s=args.seconds,
                                            max_duration_s=args.seconds))
    os.chdir(work)
    walls: dict[int, float] = {}
    try:
        with prefect_test_harness(server_startup_timeout=300):
            for nodes in order:
                cluster = work / f"cluster-{nodes}"
                cluster.mkdir()
                address, processes = start_dask_nodes(cluster, nodes, dict(os.environ))
                try:
                    settings = Settings(data_root=f"s3://bench/nodes-{nodes}",
                                        s3_endpoint_url=endpoint)
                    start = time.perf_counter()
                    state = run_flow(build_dataset, settings,
                                     RunnerConfig(kind="dask", address=address),
                                     manifest=str(manifest),
                                     overrides=[f"pose.workers={args.pose_workers}"]
                                     if args.pose_workers else [])
                    walls[nodes] = time.perf_counter() - start
                    if not state.is_completed():
                        raise SystemExit(f"build on {nodes} worker(s) failed: {state.message}")
                    print(f"{nodes} worker(s), pose.workers={args.pose_workers or 'automatic'}"
                          f": {walls[nodes]:.1f} s", flush=True)
                finally:
                    for process in processes:
                        stop(process)
    finally:
        moto.stop()
    print(f"RESULT multinode_build_1_worker_s={walls[1]:.1f} s")
    print(f"RESULT multinode_build_2_workers_s={walls[2]:.1f} s")
    print(f"RESULT multinode_scaling_efficiency={walls[1] / (2 * walls[2]):.2f} "
          f"(t1 / (2 x t2); {args.episodes} episodes of {args.seconds:.0f} s, order {args.order}, "
          f"{os.cpu_count()} CPU cores)")
    print("load average (1, 5, 15 min): " + ", ".join(f"{x:.2f}" for x in os.getloadavg()))


if __name__ == "__main__":
    main()
