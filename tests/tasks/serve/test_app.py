"""The live service over loopback: real uvicorn, real WebSocket and HTTP clients."""

from __future__ import annotations

import asyncio
import json
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator

import numpy as np
import pytest

from tasks import pepper
from tasks.serve.app import CLOSE_TRY_LATER, Models, ServiceConfig, create_app
from tasks.serve.robot import SimulatedPepper
from tasks.serve.session import LISTENING, SPEAKING, SessionConfig
from tests.flows.conftest import free_port
from tests.tasks.learning.test_served_model import _generator


def models() -> Models:
    return Models(_generator("speaking", seed=1), _generator("listening", seed=2),
                  "gesturebot-speaking v1", "gesturebot-listening v1")


class Service:
    """A uvicorn server on 127.0.0.1 in a thread, stopped by the fixture."""

    def __init__(self, app) -> None:  # noqa: ANN001
        import uvicorn

        self.port = free_port()
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=self.port,
                                                    log_level="warning", ws_max_size=65536))
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 30
        while not self.server.started:
            assert time.monotonic() < deadline and self.thread.is_alive(), "server did not start"
            time.sleep(0.05)

    @property
    def http(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def ws(self) -> str:
        return f"ws://127.0.0.1:{self.port}/session"

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(10)


@pytest.fixture
def robot() -> SimulatedPepper:
    return SimulatedPepper()


@pytest.fixture
def service(robot: SimulatedPepper) -> Iterator[Service]:
    running = Service(create_app(models(), ServiceConfig(), lambda: robot.play))
    try:
        yield running
    finally:
        running.stop()


def post(url: str, body: dict) -> tuple[int, dict]:
    request = urllib.request.Request(url, json.dumps(body).encode(),
                                     {"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(request, timeout=30) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


def test_health_page_and_one_shot_motion_over_http(service):
    with urllib.request.urlopen(f"{service.http}/health", timeout=10) as response:
        health = json.loads(response.read())
    assert health["status"] == "ok" and health["models"]["speaking"] == "gesturebot-speaking v1"
    with urllib.request.urlopen(f"{service.http}/", timeout=10) as response:
        assert b"new WebSocket" in response.read()
    status, answer = post(f"{service.http}/motion", {"text": "Hello, you big show!",
                                                     "key_every": 5})
    assert status == 200 and answer["n_frames"] == 40
    assert np.asarray(answer["keypoints"]).shape == (40, 12, 3)
    pepper.validate_timeline(pepper.Timeline.from_json(answer["pepper_timeline"]))
    assert post(f"{service.http}/motion", {"text": "?!"})[0] == 422
    assert post(f"{service.http}/motion", {"txt": "hello"})[0] == 422


def receive_until(ws, predicate, timeout_s: float = 10.0) -> list[dict]:
    messages = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        message = json.loads(ws.recv(timeout=deadline - time.monotonic()))
        messages.append(message)
        if predicate(message):
            return messages
    raise AssertionError(f"not received in {timeout_s} s: {messages[-3:]}")


def test_a_conversation_streams_listening_then_speaking_steps_ahead_of_playback(service, robot):
    from websockets.sync.client import connect

    with connect(service.ws) as ws:
        ready = json.loads(ws.recv(timeout=10))
        opened = time.monotonic()
        assert ready["type"] == "ready" and ready["step_s"] == 0.4
        assert ready["joints"] == list(pepper.JOINT_NAMES)
        ws.send(json.dumps({"type": "word", "who": "human", "word": "hi", "start_s": 0.0}))
        first = receive_until(ws, lambda m: m["type"] == "motion")
        assert first[-1]["mode"] == LISTENING
        now = time.monotonic() - opened
        ws.send(json.dumps({"type": "word", "who": "robot", "word": "hello", "start_s": now}))
        sent = time.monotonic()
        spoken = receive_until(ws, lambda m: m["type"] == "motion" and m["mode"] == SPEAKING)
        waited = time.monotonic() - sent
        step = spoken[-1]
        assert step["words"] == ["hello"] and waited < 2.0  # at once, not after the next tick
        assert np.asarray(step["keypoints"]).shape == (10, 12, 3)
        assert step["t0_s"] >= now - 0.4  # ahead of (or at) its playback time
        ws.send(json.dumps({"type": "end"}))
        with pytest.raises(Exception):  # noqa: B017 - the server closes the socket
            while True:
                ws.recv(timeout=5)
        assert ws.close_code == 1000 and ws.close_reason == "conversation ended"
    assert robot.times and robot.problems == []  # the simulated Pepper got every key in time
    assert (robot.lead_s > 0).all()


def test_bad_events_get_a_clear_error_and_the_session_goes_on(service):
    from websockets.sync.client import connect

    with connect(service.ws) as ws:
        json.loads(ws.recv(timeout=10))
        for bad, expected in (("not json", "not JSON"), ('{"type": "wave"}', "unknown event"),
                              ('{"type": "word", "who": "robot", "word": "a b", "start_s": 0}',
                               "one word"), (b"\x00\x01", "JSON text"),
                              ):
            ws.send(bad)
            errors = receive_until(ws, lambda m: m["type"] == "error")
            assert expected in errors[-1]["message"], errors[-1]
        ws.send(json.dumps({"type": "word", "who": "robot", "word": "one", "start_s": 1.0}))
        ws.send(json.dumps({"type": "word", "who": "robot", "word": "two", "start_s": 0.5}))
        errors = receive_until(ws, lambda m: m["type"] == "error")
        assert "out of order" in errors[-1]["message"]
        assert receive_until(ws, lambda m: m["type"] == "motion")[-1]["type"] == "motion"
        ws.send("x" * 70000)  # over the message limit: closed by the transport, with a reason
        with pytest.raises(Exception):  # noqa: B017
            while True:
                ws.recv(timeout=5)
        assert ws.close_code == 1009 and "exceeds limit" in ws.close_reason


def test_sessions_are_isolated(service):
    """Two conversations at once: each sees only its own words."""
    from websockets.sync.client import connect

    script = [{"type": "word", "who": "robot", "word": w, "start_s": 0.4 * i}
              for i, w in enumerate(["so", "big", "you", "know"])]
    with connect(service.ws) as a, connect(service.ws) as b:
        ids = {json.loads(a.recv(timeout=10))["session"], json.loads(b.recv(timeout=10))["session"]}
        assert len(ids) == 2
        b.send(json.dumps({"type": "word", "who": "human", "word": "other", "start_s": 0.0}))
        for event in script:
            a.send(json.dumps(event))
            b.send(json.dumps(event))
        done = lambda m: m["type"] == "motion" and m["words"][-1:] == ["know"]  # noqa: E731
        steps_a = [m for m in receive_until(a, done) if m["type"] == "motion"]
        steps_b = [m for m in receive_until(b, done) if m["type"] == "motion"]
    spoken_a = [m["words"] for m in steps_a if m["mode"] == SPEAKING]
    spoken_b = [m["words"] for m in steps_b if m["mode"] == SPEAKING]
    # Isolation, not timing: on a loaded box a late step is skipped and a session's steps may
    # split the words differently (seen: ['so'], ['big'], ...), so compare what each heard.
    words = [event["word"] for event in script]
    for spoken in (spoken_a, spoken_b):
        heard = [w for step in spoken for w in step]
        assert spoken and spoken[-1][-1] == "know" and set(heard) <= set(words), spoken
        assert list(dict.fromkeys(heard)) == [w for w in words if w in heard], spoken  # in order
    assert all("other" not in m["words"] for m in steps_a)
    assert all("other" not in m["words"] for m in steps_b if m["mode"] == SPEAKING)


class _SlowSocket:
    """A WebSocket stand-in whose client never reads: every send blocks."""

    def __init__(self) -> None:
        self.sent: list[dict] = []
        self.closed: tuple[int, str] | None = None

    async def accept(self) -> None:
        return None

    async def send_text(self, text: str) -> None:
        message = json.loads(text)
        if message["type"] == "ready":
            self.sent.append(message)
            return
        await asyncio.sleep(3600)

    async def receive_text(self) -> str:
        await asyncio.sleep(3600)
        return ""

    async def close(self, code: int, reason: str) -> None:
        self.closed = (code, reason)


def test_a_client_that_does_not_read_loses_stale_steps_then_is_closed_with_a_reason():
    from tasks.serve.app import _run_session

    config = ServiceConfig(session=SessionConfig(lead_steps=12), outbox_steps=2, max_dropped=5,
                           tick_s=0.01)
    socket = _SlowSocket()
    asyncio.run(asyncio.wait_for(_run_session(socket, models(), config, None), timeout=30))
    code, reason = socket.closed
    assert code == CLOSE_TRY_LATER and "client too slow" in reason


def test_no_request_or_event_reads_a_file_or_reaches_another_session(service):
    """Paths and other sessions' ids in requests and events are only text: refused or
    treated as words, never opened; the files' contents never come back."""
    from websockets.sync.client import connect

    secret = open("/etc/passwd").read().splitlines()[0]  # noqa: SIM115 - a file that exists
    for path in ("/../../etc/passwd", "/%2e%2e/%2e%2e/etc/passwd", "/static/../etc/passwd",
                 "/file:///etc/passwd"):
        try:
            with urllib.request.urlopen(f"{service.http}{path}", timeout=10) as response:
                body = response.read().decode(errors="replace")
        except urllib.error.HTTPError as exc:
            assert exc.code in (404, 405), path
            body = exc.read().decode(errors="replace")
        assert secret not in body, path
    status, answer = post(f"{service.http}/motion", {"text": "/etc/passwd"})
    assert status == 200 and [w["word"] for w in answer["words"]] == ["etc", "passwd"]
    with connect(service.ws) as other, connect(service.ws) as ws:
        other_id = json.loads(other.recv(timeout=10))["session"]
        json.loads(ws.recv(timeout=10))
        replies = []
        for event in ({"type": "load", "path": "/etc/passwd"},
                      {"type": "keypoints", "t_s": 0.1, "keypoints": "/etc/passwd"},
                      {"type": "word", "who": "robot", "word": "/etc/passwd", "start_s": 0.0},
                      {"type": "word", "who": other_id, "word": "hi", "start_s": 0.0}):
            ws.send(json.dumps(event))
            replies += receive_until(ws, lambda m: m["type"] == "error")
        errors = [m["message"] for m in replies if m["type"] == "error"]
        assert len(errors) == 4 and "unknown event type" in errors[0]
        assert "must be 12" in errors[1] and "one word" in errors[2] and "'who'" in errors[3]
        ws.send(json.dumps({"type": "word", "who": "robot", "word": "hello", "start_s": 0.5,
                            "session": other_id}))  # naming another session changes nothing
        mine = receive_until(ws, lambda m: m["type"] == "motion" and m["mode"] == SPEAKING)
        theirs = receive_until(other, lambda m: m["type"] == "motion" and m["step"] >= 2)
        assert all(secret not in json.dumps(m) for m in replies + mine)
        assert all(m["mode"] == LISTENING for m in theirs if m["type"] == "motion")
