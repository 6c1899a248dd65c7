"""`gesturebot serve`: the live gesture service (FastAPI + uvicorn, 127.0.0.1 by default).

Endpoints:

* ``GET /`` the live page (an avatar and Pepper moving from typed text or a scripted dialogue);
* ``GET /health`` the loaded models;
* ``POST /motion`` one-shot text -> motion: ``{"text": "...", "key_every": 10}`` -> the served
  model's output (keypoints, Pepper timeline, words; tasks/learning/served_model.py);
* ``WS /session`` one conversation (tasks/serve/session.py): the server greets with ``ready``
  (the clock starts there), the client sends word / keypoints / end events, the server streams
  ``motion`` steps ahead of playback and answers a bad event with an ``error`` message (the
  session goes on).

Steps are made by one `StepEngine` (tasks/serve/engine.py) for all sessions: every `tick_s` the
due steps of every session are computed in one batched model call per model on a worker
thread, so the event loop only moves messages (pings, new sessions and slow clients never wait
for the models).

The champion models are loaded once, when the service starts; sessions share them read-only
and nothing else: a session has no name another can address, and no event names a file.

Back-pressure: each session's outgoing steps wait in a bounded queue. A client that does not
read them loses the oldest (stale) steps first, counted in every message's ``dropped``; when it
has fallen `max_dropped` steps behind, the session is closed with code 1013 and the reason.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import secrets
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import numpy as np
import orjson
from fastapi import FastAPI, WebSocket, WebSocketDisconnect
from fastapi.responses import HTMLResponse, JSONResponse
from pydantic import BaseModel, Field

from storage_schemas.core.errors import GesturebotError
from storage_schemas.core.vocab import LISTENING, SPEAKING
from tasks.learning.served_model import MotionGenerator, pepper_timeline, text_words
from tasks.pepper import JOINT_NAMES, PEPPER_LIMITS
from tasks.serve.engine import StepEngine
from tasks.serve.session import STEP_S, ProtocolError, Session, SessionConfig, Step

log = logging.getLogger(__name__)

# WebSocket close codes (RFC 6455 / IANA registry)
CLOSE_NORMAL, CLOSE_POLICY, CLOSE_TOO_BIG, CLOSE_ERROR, CLOSE_TRY_LATER = 1000, 1008, 1009, \
    1011, 1013


@dataclass(frozen=True)
class ServiceConfig:
    """Limits of the service (per session unless said)."""

    session: SessionConfig = field(default_factory=SessionConfig)
    tick_s: float = 0.05  # how often the engine makes the due steps of all sessions (batched)
    max_batch_steps: int = 64  # steps per batch at most (the rest in the next tick)
    outbox_steps: int = 8  # steps queued for a slow client
    max_dropped: int = 25  # steps a client may lose (10 s) before the session is closed
    max_message_bytes: int = 64 * 1024
    max_errors: int = 100  # bad events before the session is closed
    max_sessions: int = 200
    max_text_words: int = 200  # one-shot requests


@dataclass(frozen=True)
class Models:
    """The two served models and their registry names."""

    speaking: MotionGenerator
    listening: MotionGenerator
    speaking_label: str = SPEAKING
    listening_label: str = LISTENING


class MotionRequest(BaseModel):
    text: str = Field(..., description="what the robot says")
    key_every: int = Field(10, ge=1, le=50, description="Pepper key frames: 1 in N")


StepSink = Callable[[Step, float], None]  # (step, session time now): a robot bridge


def _page() -> str:
    return resources.files("tasks.serve").joinpath("page.html").read_text()


def create_app(models: Models, config: ServiceConfig | None = None,
               robot_sink: Callable[[], StepSink | None] | None = None) -> FastAPI:
    """The service over already-loaded models. `robot_sink` gives a session's robot (or None)."""
    config = config or ServiceConfig()
    engine = StepEngine(config.tick_s, config.max_batch_steps)

    @contextlib.asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        try:
            yield
        finally:
            engine.close()

    app = FastAPI(title="gesturebot", version="1", lifespan=lifespan,
                  description="Live body gestures for robots and avatars (seq2seq, Hua et al.)")
    app.state.sessions = 0
    app.state.started = time.time()
    app.state.engine = engine

    @app.get("/", response_class=HTMLResponse)
    def page() -> str:
        return _page()

    @app.get("/health")
    def health() -> dict[str, Any]:
        return {"status": "ok", "sessions": app.state.sessions,
                "models": {SPEAKING: models.speaking_label,
                           LISTENING: models.listening_label},
                "method": models.speaking.card.method, "engine": engine.stats()}

    @app.post("/motion")
    def motion(request: MotionRequest) -> JSONResponse:
        words = text_words(request.text)
        if not words:
            return JSONResponse({"error": f"text {request.text!r} holds no words"}, 422)
        if len(words) > config.max_text_words:
            return JSONResponse({"error": f"{len(words)} words: at most "
                                          f"{config.max_text_words} per request"}, 413)
        spoken = models.speaking.speak(words)
        return JSONResponse({
            "model": models.speaking_label, "fps": 25.0, "n_frames": len(spoken.vectors),
            "words": [{"word": w, "start_s": s, "end_s": e} for w, s, e in spoken.words],
            "keypoints": np.round(spoken.keypoints, 4).tolist(),
            "pepper_timeline": pepper_timeline(spoken.vectors, request.key_every),
        })

    @app.websocket("/session")
    async def session(websocket: WebSocket) -> None:
        await websocket.accept()
        if app.state.sessions >= config.max_sessions:
            await websocket.close(CLOSE_TRY_LATER, f"the service is full ({config.max_sessions} "
                                                   "sessions): try again later")
            return
        app.state.sessions += 1
        try:
            await _run_session(websocket, models, config,
                               robot_sink() if robot_sink is not None else None, engine)
        finally:
            app.state.sessions -= 1

    return app


async def _run_session(websocket: WebSocket, models: Models, config: ServiceConfig,
                       robot: StepSink | None, engine: StepEngine | None = None) -> None:
    """One conversation on `websocket`; its steps are made by the service's `engine` (a
    private one when None, as in tests)."""
    own_engine = engine is None
    engine = engine or StepEngine(config.tick_s, config.max_batch_steps)
    conversation = Session(models.speaking, models.listening, config.session)
    session_id = secrets.token_hex(8)
    outbox: asyncio.Queue[dict[str, Any]] = asyncio.Queue(maxsize=config.outbox_steps)
    state: dict[str, Any] = {"dropped": 0, "errors": 0, "close": None}
    opened = time.monotonic()
    closing = asyncio.Event()

    def clock() -> float:
        return time.monotonic() - opened

    def close(code: int, reason: str) -> None:
        if state["close"] is None:
            state["close"] = (code, reason)
        closing.set()

    def emit(steps: list[Step]) -> None:
        for step in steps:
            if robot is not None:
                robot(step, clock())
            message = step.to_message(state["dropped"], conversation.skipped)
            while outbox.full():  # the client is slow: the oldest step is stale, drop it
                outbox.get_nowait()
                state["dropped"] += 1
            outbox.put_nowait(message)
        if state["dropped"] > config.max_dropped:
            close(CLOSE_TRY_LATER, f"client too slow: {state['dropped']} motion steps were not "
                                   "read in time")

    def fail(exc: BaseException) -> None:
        log.error("session %s: its steps failed: %s", session_id, exc)
        close(CLOSE_ERROR, f"internal error: {exc}"[:120])

    await _send(websocket, {
        "type": "ready", "session": session_id, "step_s": STEP_S, "fps": 25.0,
        "lead_steps": config.session.lead_steps, "joints": list(JOINT_NAMES),
        "limits": {n: [lim.lower, lim.upper] for n, lim in PEPPER_LIMITS.items()},
        "models": {SPEAKING: models.speaking_label, LISTENING: models.listening_label},
    })
    key = engine.add(conversation, clock, emit, fail)

    async def receive() -> None:
        while state["close"] is None:
            try:
                text = await websocket.receive_text()
            except WebSocketDisconnect:
                close(CLOSE_NORMAL, "client left")
                return
            except KeyError:  # a binary frame: starlette has no 'text' in the message
                text = None
            if text is None or len(text.encode()) > config.max_message_bytes:
                await _error(websocket, state, config, "events are JSON text messages of at "
                             f"most {config.max_message_bytes} bytes")
                continue
            try:
                event = orjson.loads(text)
                conversation.accept(event, clock())
            except orjson.JSONDecodeError as exc:
                await _error(websocket, state, config, f"not JSON: {exc.msg} at {exc.pos}")
                continue
            except ProtocolError as exc:
                await _error(websocket, state, config, str(exc))
                continue
            if conversation.ended:
                await engine.settle()  # the steps due now go out before the close
                close(CLOSE_NORMAL, "conversation ended")
                return
            if conversation.urgent:  # a robot turn's first word: motion now, not next tick
                engine.wake(urgent=True)
        closing.set()

    async def send() -> None:
        while True:
            message = await outbox.get()
            await _send(websocket, message)

    tasks = [asyncio.create_task(t()) for t in (receive, send)]
    try:
        await asyncio.wait([*tasks, asyncio.create_task(closing.wait())],
                           return_when=asyncio.FIRST_COMPLETED)
        engine.remove(key)
        for t in tasks:
            if t.done() and not t.cancelled() and t.exception() is not None:
                raise t.exception()  # type: ignore[misc]
        # a clean end delivers every step already produced (a slow client gets no more time)
        if state["close"] is not None and state["close"][0] == CLOSE_NORMAL:
            tasks[1].cancel()
            with contextlib.suppress(Exception):
                while not outbox.empty():
                    await asyncio.wait_for(_send(websocket, outbox.get_nowait()),
                                           timeout=1.0)
    except (WebSocketDisconnect, RuntimeError):
        close(CLOSE_NORMAL, "client left")
    except GesturebotError as exc:
        log.exception("session %s failed", session_id)
        close(CLOSE_ERROR, f"internal error: {exc}"[:120])
    finally:
        engine.remove(key)
        for t in tasks:
            t.cancel()
        if own_engine:
            engine.close()
        code, reason = state["close"] or (CLOSE_NORMAL, "done")
        with contextlib.suppress(Exception):
            await websocket.close(code, reason[:120])
        log.info("session %s closed (%s: %s), %d steps, %d dropped", session_id, code, reason,
                 conversation.next_step, state["dropped"])


async def _send(websocket: WebSocket, message: dict[str, Any]) -> None:
    """One JSON text message. orjson, not the json module: a step holds ~400 floats, which
    json.dumps writes in ~0.5 ms and orjson in ~0.04 ms, on the event loop that every session
    shares (measured)."""
    await websocket.send_text(orjson.dumps(message).decode())


async def _error(websocket: WebSocket, state: dict[str, Any], config: ServiceConfig,
                 message: str) -> None:
    state["errors"] += 1
    await _send(websocket, {"type": "error", "message": message})
    if state["errors"] >= config.max_errors and state["close"] is None:
        state["close"] = (CLOSE_POLICY, f"{state['errors']} bad events: fix the client")
