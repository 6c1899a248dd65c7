"""Wall time of a fully cached `gesturebot build` of a 2-video show, as a user runs it.

Builds a Synth Show of 2 rendered 10-second episodes once (all stages, real pose model), then
times the unchanged rebuild as a command line (`gesturebot build <manifest>`, a fresh process:
imports included):

- `server`: against a running Prefect server (`PREFECT_API_URL` set, as after
  `make prefect-server`); target <= 10 s;
- `ephemeral`: no server, Prefect starts a temporary API inside the command.

    .venv/bin/python tests/benchmarks/bench_cached_rebuild.py [--repeat 3] [--keep DIR]

Prints `RESULT cached_rebuild_server_s=...` and `RESULT cached_rebuild_ephemeral_s=...` (the
best of --repeat, with every run and the command's CPU time, which a busy box does not
stretch), the CLI's bare start-up (`gesturebot --help`) and the load average.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent



def _offline_env() -> dict[str, str]:
    sys.path.insert(0, str(REPO))
    from storage_schemas.core.settings import OFFLINE_ENV

    return dict(OFFLINE_ENV)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _start_server(home: Path, env: dict[str, str]) -> tuple[subprocess.Popen, str]:
    port = _free_port()
    api = f"http://127.0.0.1:{port}/api"
    log = (home / "server.log").open("wb")
    server = subprocess.Popen(
        [str(BIN / "prefect"), "server", "start", "--host", "127.0.0.1", "--port", str(port)],
        cwd=home, env={**env, "PREFECT_API_URL": api}, stdout=log, stderr=subprocess.STDOUT,
        start_new_session=True)
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(f"{api}/health", timeout=2) as response:
                if response.status == 200:
                    return server, api
        except OSError:
            time.sleep(0.5)
    server.kill()
    raise RuntimeError("prefect server did not become healthy in 180 s")


CPU: list[float] = []  # CPU seconds (user + system) of each timed command, in order


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _timed(argv: list[str], env: dict[str, str]) -> float:
    cpu = _children_cpu()
    start = time.perf_counter()
    done = subprocess.run(argv, cwd=REPO, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    CPU.append(_children_cpu() - cpu)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed:\n{done.stdout[-3000:]}\n"
                           f"{done.stderr[-3000:]}")
    return wall


def _best(walls: list[float], cpus: list[float]) -> str:
    """The best wall time, every run's wall time, and the command's own CPU time (load-proof)."""
    return (f"{min(walls):.2f} s (runs {', '.join(f'{t:.2f}' for t in walls)}; CPU of the "
            f"command {min(cpus):.2f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--keep", type=Path, default=None,
                        help="reuse/keep this work folder (the first build is then cached)")
    args = parser.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="bench-rebuild-"))
    work.mkdir(parents=True, exist_ok=True)
    manifest = work / "bench.toml"
    sys.path.insert(0, str(REPO))
    from tasks.sources.manifest import synth_manifest_text

    manifest.write_text(synth_manifest_text("bench", "The Benchmark Synth Show", episodes=2,
                                            seed=11, min_duration_s=10.0, max_duration_s=10.0))
    home = work / "prefect-home"
    home.mkdir(exist_ok=True)
    env = {**os.environ, **_offline_env(), "PREFECT_HOME": str(home),
           "GESTUREBOT_DATA": str(work / "data"), "PREFECT_LOGGING_LEVEL": "WARNING"}
    env.pop("PREFECT_API_URL", None)
    # As a user's Python does: the first build leaves .pyc files, the rebuilds load them.
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    build = [str(BIN / "gesturebot"), "build", str(manifest)]
    server, api = _start_server(home, env)
    try:
        with_server = {**env, "PREFECT_API_URL": api}
        first = _timed(build, with_server)
        print(f"first build (2 rendered episodes, every stage): {first:.1f} s", flush=True)
        served = [_timed(build, with_server) for _ in range(args.repeat)]
        served_cpu = CPU[-args.repeat:]
    finally:
        server.terminate()
        server.wait(30)
    ephemeral = [_timed(build, env) for _ in range(args.repeat)]
    ephemeral_cpu = CPU[-args.repeat:]
    startup = min(_timed([str(BIN / "gesturebot"), "--help"], env) for _ in range(3))
    print(f"RESULT cached_rebuild_server_s={_best(served, served_cpu)}; target <= 10)")
    print(f"RESULT cached_rebuild_ephemeral_s={_best(ephemeral, ephemeral_cpu)})")
    print(f"RESULT cli_startup_s={startup:.2f} s")
    # The box's load: on a shared machine the wall times stretch with it, the CPU times do not.
    print("load average (1, 5, 15 min): " + ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    if args.keep is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
