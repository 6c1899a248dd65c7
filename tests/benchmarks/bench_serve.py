"""Load on the live service: N concurrent conversations against one `gesturebot serve` process.

The service runs in its own process (uvicorn, one event loop, torch on 1 thread) with
paper-size networks (hidden 360; random weights: the compute is what is measured, not the
gestures), or the registry's champions with `--champion`. Each client runs a two-person
dialogue over real loopback WebSockets: human turns send a word every 0.4 s and the human's
keypoints at `--keypoint-fps`, robot turns a word every 0.4 s; turns change every few words.

Prints `RESULT` lines (a session the service closes early is counted, never raised):
* `step_compute_ms_p50/p99`: the service's compute per 10-frame step, i.e. each step's share
  of the batch that made it (model + retargeting + blending; `compute_ms` of every step
  message), target <= 10 ms p99; `batch_ms_p50/p99` and `batch_steps_mean`: the wall time of
  those batches (what a step waited for) and their size (steps of all sessions);
* `first_motion_ms_p50/p99`: from sending the first word of a robot turn to receiving its
  speaking step (wall clock, client side), target <= 150 ms;
* `late_steps`: steps received after their playback time; `dropped_steps`: steps the service
  dropped because a client read too slowly; `skipped_steps`: steps the service did not make
  because their playback was over when their turn came (it fell behind);
  `sessions_completed` / `sessions_closed_early` (with each close reason printed above);
  `load_average_1min` of the machine when the run ended.

The clients encode and decode with orjson, so that on a shared box they take little of the CPU
the service is measured on. The machine may be shared: say so when you quote the numbers. Usage:

    .venv/bin/python tests/benchmarks/bench_serve.py [--sessions 50] [--seconds 20]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import orjson

ROOT = Path(__file__).resolve().parents[2]
DIALOGUE = ("so tell me about the big show you did last week",
            "i think you know it was really big and we had a lot of people there",
            "what did you like most about it",
            "the music and the way everyone was dancing all night")


def paper_models():  # noqa: ANN201
    """Paper-size speaking and listening generators with random weights and vocabulary."""
    import torch

    from models.seq2seq import build_model
    from storage_schemas.core.skeleton import WORD_DIM
    from tasks.learning.served_model import ModelCard, MotionGenerator, Vocabulary, text_words
    from tasks.learning.train import model_config
    from tasks.serve.app import Models

    words = sorted({w for line in DIALOGUE for w in text_words(line)})
    rng = np.random.default_rng(0)
    vocabulary = Vocabulary(tuple(words), rng.normal(0, 0.3, (len(words), WORD_DIM)).astype(
        np.float32), np.zeros(WORD_DIM, np.float32))
    generators = {}
    for kind in ("speaking", "listening"):
        torch.manual_seed(0)
        network = build_model(kind, model_config())
        card = ModelCard(kind=kind, method="vector", show="bench", network=network.config)
        generators[kind] = MotionGenerator(network, vocabulary, card)
    return Models(generators["speaking"], generators["listening"], "random speaking (paper size)",
                  "random listening (paper size)")


def run_server(port: int, champion: bool) -> None:
    import torch
    import uvicorn

    from tasks.serve.app import Models, ServiceConfig, create_app

    torch.set_num_threads(1)
    if champion:
        from storage_schemas.core.settings import Settings, apply_offline_env
        from tasks.motion.champion import load_registered_model

        apply_offline_env()
        settings = Settings.from_env()
        s, li = (load_registered_model(settings, k) for k in ("speaking", "listening"))
        models = Models(s.generator, li.generator, s.label, li.label)
    else:
        models = paper_models()
    uvicorn.run(create_app(models, ServiceConfig()), host="127.0.0.1", port=port,
                log_level="warning", ws_max_size=65536)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def person(n: int, seed: int) -> np.ndarray:
    from tasks.gesture.normalize import vectors_to_coordinates

    rest = np.zeros((12, 3))
    rest[1:, 2] = 1.0
    rng = np.random.default_rng(seed)
    wobble = rng.normal(0, 0.2, (n, 12, 3)).cumsum(axis=0) * 0.03
    return np.round(vectors_to_coordinates(rest[None] + wobble), 4)


async def conversation(url: str, seconds: float, keypoint_fps: float, seed: int,
                       stats: dict[str, list]) -> None:
    """One client's dialogue; a session the service closes early is recorded, not raised."""
    import websockets

    counts = {"dropped": 0, "skipped": 0}  # the session's last reported totals
    try:
        await _conversation(url, seconds, keypoint_fps, seed, stats, counts)
    except websockets.ConnectionClosed as exc:
        rcvd = exc.rcvd
        stats["closes"].append(f"{rcvd.code} {rcvd.reason}" if rcvd else "no close frame")
    except (OSError, TimeoutError, websockets.InvalidHandshake) as exc:
        stats["closes"].append(f"{type(exc).__name__}: {exc}")
    finally:
        stats["dropped"].append(counts["dropped"])
        stats["skipped"].append(counts["skipped"])


async def _conversation(url: str, seconds: float, keypoint_fps: float, seed: int,
                        stats: dict[str, list], counts: dict[str, int]) -> None:
    import websockets

    from tasks.learning.served_model import text_words

    async with websockets.connect(url, max_size=2 ** 22, open_timeout=60) as ws:
        ready = orjson.loads(await ws.recv())
        opened = time.monotonic()
        assert ready["type"] == "ready"
        waiting: dict[str, float] = {}  # robot turn's first word -> when it was sent

        async def reader() -> None:
            async for raw in ws:
                message = orjson.loads(raw)
                now = time.monotonic() - opened
                if message["type"] != "motion":
                    stats["errors"].append(message.get("message", ""))
                    continue
                stats["compute_ms"].append(message["compute_ms"])
                stats["batch_ms"].append(message["batch_ms"])
                stats["batch_steps"].append(message["batch_steps"])
                stats["late"].append(float(now > message["t0_s"] + 0.4))
                counts["dropped"], counts["skipped"] = message["dropped"], message["skipped"]
                if message["mode"] == "speaking" and message["words"]:
                    # the turn's first step (or the first made, its words from the turn's
                    # first: a skipped step's words stay in the window)
                    sent = waiting.pop(message["words"][0], None)
                    if sent is not None:
                        stats["first_motion_ms"].append((time.monotonic() - sent) * 1e3)

        read = asyncio.create_task(reader())
        body = person(int(seconds * 25) + 50, seed)
        t = 0.2 + (seed % 10) * 0.04  # sessions do not all speak on the same beat
        turn = seed % 2
        line = seed % len(DIALOGUE)
        frame = 0
        while t < seconds and not read.done():
            who = "robot" if turn % 2 else "human"
            for i, word in enumerate(text_words(DIALOGUE[line % len(DIALOGUE)])[:6]):
                start = t + 0.4 * i
                while time.monotonic() - opened < start:
                    if who == "human" and keypoint_fps > 0:
                        now = time.monotonic() - opened
                        await ws.send(orjson.dumps({"type": "keypoints",
                                                    "t_s": round(now, 4),
                                                    "keypoints": body[frame].tolist()}).decode())
                        frame += 1
                        await asyncio.sleep(1 / keypoint_fps)
                    else:
                        await asyncio.sleep(max(0.0, start - (time.monotonic() - opened)))
                if who == "robot" and i == 0:
                    waiting[word] = time.monotonic()
                await ws.send(orjson.dumps({"type": "word", "who": who, "word": word,
                                            "start_s": round(time.monotonic() - opened, 4)}
                                           ).decode())
            t += 0.4 * 6 + 0.8
            turn += 1
            line += 1
        await ws.send(orjson.dumps({"type": "end"}).decode())
        await asyncio.wait_for(read, timeout=30)
        stats["sessions"].append(1.0)
        if ws.close_code != 1000:
            stats["closes"].append(f"{ws.close_code} {ws.close_reason}")


async def load(url: str, sessions: int, seconds: float, keypoint_fps: float
               ) -> dict[str, list]:
    stats: dict[str, list] = {k: [] for k in ("compute_ms", "batch_ms", "batch_steps",
                                              "first_motion_ms", "late", "dropped", "skipped",
                                              "errors", "sessions", "closes")}
    await asyncio.gather(*(conversation(url, seconds, keypoint_fps, i, stats)
                           for i in range(sessions)))
    return stats


def percentile(values: list[float], q: float) -> str:
    return f"{np.percentile(values, q):.2f}" if len(values) else "nan"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=50)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--keypoint-fps", type=float, default=10.0)
    parser.add_argument("--champion", action="store_true", help="the registry's champions")
    parser.add_argument("--server", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.server:
        run_server(args.server, args.champion)
        return
    port = free_port()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    server = subprocess.Popen([sys.executable, __file__, "--server", str(port)]
                              + (["--champion"] if args.champion else []), env=env)
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=2).close()
                break
            except OSError:
                if time.monotonic() > deadline or server.poll() is not None:
                    raise SystemExit("the service did not start") from None
                time.sleep(0.3)
        load_before = os.getloadavg()
        started = time.monotonic()
        stats = asyncio.run(load(f"ws://127.0.0.1:{port}/session", args.sessions, args.seconds,
                                 args.keypoint_fps))
        wall = time.monotonic() - started
    finally:
        server.terminate()
        server.wait(10)
    load_after = os.getloadavg()
    print(f"{args.sessions} sessions x {args.seconds:.0f} s, keypoints at "
          f"{args.keypoint_fps:.0f} fps, {wall:.1f} s wall; load average (1, 5 min) "
          f"{load_before[0]:.1f}/{load_before[1]:.1f} before, "
          f"{load_after[0]:.1f}/{load_after[1]:.1f} after, on {os.cpu_count()} cores")
    for reason in sorted(set(stats["closes"])):
        print(f"closed early ({stats['closes'].count(reason)} sessions): {reason}")
    for error in sorted(set(stats["errors"]))[:5]:
        print(f"error message: {error}")
    print(f"RESULT sessions={args.sessions}")
    print(f"RESULT sessions_completed={int(sum(stats['sessions']))}")
    print(f"RESULT sessions_closed_early={len(stats['closes'])}")
    print(f"RESULT steps={len(stats['compute_ms'])}")
    print(f"RESULT step_compute_ms_p50={percentile(stats['compute_ms'], 50)}")
    print(f"RESULT step_compute_ms_p99={percentile(stats['compute_ms'], 99)}")
    print(f"RESULT batch_ms_p50={percentile(stats['batch_ms'], 50)}")
    print(f"RESULT batch_ms_p99={percentile(stats['batch_ms'], 99)}")
    print(f"RESULT batch_steps_mean={np.mean(stats['batch_steps'] or [np.nan]):.1f}")
    print(f"RESULT first_motion_ms_p50={percentile(stats['first_motion_ms'], 50)}")
    print(f"RESULT first_motion_ms_p99={percentile(stats['first_motion_ms'], 99)}")
    print(f"RESULT late_steps={int(sum(stats['late']))}")
    print(f"RESULT dropped_steps={int(sum(stats['dropped']))}")
    print(f"RESULT skipped_steps={int(sum(stats['skipped']))}")
    print(f"RESULT error_messages={len(stats['errors'])}")
    print(f"RESULT load_average_1min={load_after[0]:.1f}")


if __name__ == "__main__":
    main()
