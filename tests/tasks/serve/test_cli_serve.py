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


@pytest.mark.slow
def test_talk_to_it_as_the_readme_says(settings, tmp_path):
    # the champions, as `make demo` leaves them: both models registered, alias `champion`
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
    log = tmp_path / "serve.log"
    # the README's command verbatim, from the repository root; only the port is free here
    # (tests never bind fixed ports): the service says which one it got
    command = readme_command() + ["--port", "0"]
    with log.open("wb") as out:
        process = subprocess.Popen(command, cwd=ROOT, env=env, stdout=out,
                                   stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        while not (found := re.search(r"Uvicorn running on http://127\.0\.0\.1:(\d+)",
                                      log.read_text(errors="replace"))):
            assert process.poll() is None, log.read_text()[-3000:]
            assert time.monotonic() < deadline, log.read_text()[-3000:]
            time.sleep(0.3)
        base = f"127.0.0.1:{found.group(1)}"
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
