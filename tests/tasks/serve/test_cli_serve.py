"""The README's "Talk to it" section, followed as written: its one command starts the service on
the registry's champions, then its HTTP and WebSocket examples answer over loopback."""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from tasks.core import mlflow_store
from tasks.learning import registry
from tasks.learning.train import TrainConfig, model_config, train
from tests.flows.conftest import stop
from tests.models.factories import write_samples

ROOT = Path(__file__).resolve().parents[3]
SECTION = "### Talk to it"


def readme_section() -> str:
    text = (ROOT / "README.md").read_text()
    start = text.index(SECTION)
    end = text.index("\n### ", start + len(SECTION))
    return text[start:end]


def readme_command() -> list[str]:
    """The section's one command (its first bash block, the comment dropped)."""
    block = re.search(r"```bash\n(.*?)```", readme_section(), re.S)
    assert block, "the Talk to it section has no bash block"
    lines = [line.split("#", 1)[0].strip() for line in block.group(1).splitlines()]
    commands = [line for line in lines if line]
    assert len(commands) == 1, f"the section should start the service with one command: {commands}"
    return shlex.split(commands[0])


def readme_events() -> list[dict]:
    """The JSON events the section shows, in its order (a word, keypoints, end)."""
    snippets = re.findall(r"`(\{\"type\": [^`]*\})`", readme_section())
    events = []
    for snippet in snippets:
        try:
            events.append(json.loads(snippet))
        except json.JSONDecodeError:  # the keypoints example abbreviates its 12 triples
            continue
    return events


def test_the_readme_names_one_command_and_valid_events():
    assert readme_command()[:2] == [".venv/bin/gesturebot", "serve"]
    kinds = [e["type"] for e in readme_events()]
    assert kinds[0] == "word" and kinds[-1] == "end"


def register_champions(settings) -> dict[str, str]:  # noqa: ANN001
    """The champions as `make demo` leaves them (both models, alias `champion`); the env."""
    write_samples(settings)
    config = TrainConfig(model=model_config(hidden_size=16), max_epochs=2, batch_size=16,
                         progress=False)
    client = mlflow_store.client(settings)
    for kind in ("speaking", "listening"):
        trained = train(settings, "tiny", kind, "vector", "both", config)
        client.set_registered_model_alias(trained.model_name, registry.CHAMPION,
                                          trained.model_version)
    env = {**os.environ, "GESTUREBOT_DATA": settings.data_root}
    env.pop("MLFLOW_TRACKING_URI", None)  # the registry under the data root
    return env


def start(command: list[str], env: dict[str, str], log: Path) -> tuple[subprocess.Popen, str]:
    """Run `command` from the repository root; wait for uvicorn's address (host:port)."""
    with log.open("wb") as out:
        process = subprocess.Popen(command, cwd=ROOT, env=env, stdout=out,
                                   stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.monotonic() + 180
    while not (found := re.search(r"Uvicorn running on http://127\.0\.0\.1:(\d+)",
                                  log.read_text(errors="replace"))):
        if process.poll() is not None or time.monotonic() > deadline:
            stop(process)
            raise AssertionError(log.read_text()[-3000:])
        time.sleep(0.3)
    return process, f"127.0.0.1:{found.group(1)}"


@pytest.mark.slow
def test_talk_to_it_as_the_readme_says(settings, tmp_path):
    env = register_champions(settings)
    # the README's command verbatim, from the repository root; only the port is free here
    # (tests never bind fixed ports): the service says which one it got
    process, base = start(readme_command() + ["--port", "0"], env, tmp_path / "serve.log")
    try:
        with urllib.request.urlopen(f"http://{base}/health", timeout=10) as response:
            health = json.loads(response.read())
        assert health["models"] == {"speaking": "gesturebot-speaking v1",
                                    "listening": "gesturebot-listening v1"}
        with urllib.request.urlopen(f"http://{base}/", timeout=10) as response:
            assert b"new WebSocket" in response.read()  # the live page
        request = urllib.request.Request(
            f"http://{base}/motion", json.dumps({"text": "hello you big show",
                                                 "key_every": 10}).encode(),
            {"Content-Type": "application/json"})
        with urllib.request.urlopen(request, timeout=30) as response:
            answer = json.loads(response.read())
        assert answer["n_frames"] == 40 and len(answer["words"]) == 4

        from websockets.sync.client import connect

        with connect(f"ws://{base}/session") as ws:
            ready = json.loads(ws.recv(timeout=10))
            assert ready["type"] == "ready" and ready["step_s"] == 0.4
            events = readme_events()
            for event in events[:-1]:
                ws.send(json.dumps(event))
            spoken = None
            deadline = time.monotonic() + 20
            while spoken is None and time.monotonic() < deadline:
                message = json.loads(ws.recv(timeout=20))
                assert message["type"] == "motion", message
                if message["mode"] == "speaking":
                    spoken = message
            assert spoken is not None and spoken["words"] == [events[0]["word"]]
            assert len(spoken["pepper"]["angles"]) == 1  # one Pepper key per step
            ws.send(json.dumps(events[-1]))  # end
            with pytest.raises(Exception):  # noqa: B017 - the server closes the socket
                while True:
                    ws.recv(timeout=10)
            assert ws.close_code == 1000 and ws.close_reason == "conversation ended"
    finally:
        stop(process)


QI_STUB = """
import json, os, time

class _Post:
    def angleInterpolation(self, names, angles, times, absolute):
        with open(os.environ["QI_STUB_LOG"], "a") as out:
            out.write(json.dumps({"at": time.monotonic(), "names": names, "angles": angles,
                                  "times": times, "absolute": absolute}) + "\\n")

class _Motion:
    post = _Post()
    def wakeUp(self):
        pass

class Session:
    def connect(self, url):
        if not url.startswith("tcp://"):
            raise RuntimeError("not a NAOqi address")
    def service(self, name):
        assert name == "ALMotion"
        return _Motion()
"""


@pytest.mark.slow
def test_serve_with_robot_streams_every_key_ahead_within_limits_to_the_simulated_pepper(
        settings, tmp_path):
    """`gesturebot serve --robot tcp://...`: the NAOqi client posts each step's keys (a stand-in
    `qi` module records them); replayed on the simulated Pepper (URDF limits and velocities),
    every key arrived before its time, inside the limits, never too fast, turn changes too."""
    from websockets.sync.client import connect

    from tasks.pepper import JOINT_NAMES
    from tasks.serve.robot import SimulatedPepper
    from tasks.serve.session import Step

    env = register_champions(settings)
    (tmp_path / "stub").mkdir()
    (tmp_path / "stub" / "qi.py").write_text(QI_STUB)
    calls = tmp_path / "qi.jsonl"
    paths = [str(tmp_path / "stub"), *filter(None, [env.get("PYTHONPATH")])]
    env |= {"PYTHONPATH": os.pathsep.join(paths), "QI_STUB_LOG": str(calls)}
    process, base = start(readme_command() + ["--port", "0", "--robot", "tcp://127.0.0.1:9559"],
                          env, tmp_path / "serve.log")
    try:
        with connect(f"ws://{base}/session") as ws:
            assert json.loads(ws.recv(timeout=10))["type"] == "ready"
            opened = time.monotonic()
            script = [("human", "so", 0.2), ("human", "tell", 0.6), ("robot", "hello", 1.2),
                      ("robot", "big", 1.6), ("robot", "show", 2.0), ("human", "wow", 2.6)]
            for who, word, start_s in script:
                while time.monotonic() - opened < start_s - 0.3:
                    time.sleep(0.02)
                ws.send(json.dumps({"type": "word", "who": who, "word": word,
                                    "start_s": start_s}))
            while time.monotonic() - opened < 3.4:
                time.sleep(0.05)
            ws.send(json.dumps({"type": "end"}))
            with pytest.raises(Exception):  # noqa: B017 - the server closes the socket
                while True:
                    ws.recv(timeout=10)
    finally:
        stop(process)
    posted = [json.loads(line) for line in calls.read_text().splitlines()]
    assert len(posted) >= 8, posted  # one post per 0.4 s step
    robot = SimulatedPepper()
    origin = posted[0]["at"]
    for i, call in enumerate(posted):
        assert call["names"] == list(JOINT_NAMES) and call["absolute"] is True
        ahead = np.asarray(call["times"])  # (J, K) seconds from the post
        angles = np.asarray(call["angles"]).T  # (K, J)
        now = call["at"] - origin
        robot.play(Step(i, now, "?", np.zeros((10, 12, 3)), now + ahead[0], angles, (), 0.0),
                   now)
    assert robot.problems == []
    assert (robot.lead_s > 0).all()
    # the keys keep the session's 0.4 s grid on the robot's clock (none skipped or doubled)
    np.testing.assert_allclose(np.diff(robot.times), 0.4, atol=0.05)
