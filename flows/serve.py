"""`gesturebot serve`: the live gesture service on the champion models (tasks/serve/app.py)."""

from __future__ import annotations

import typer

from flows import console

DEFAULT_PORT = 8765


def serve(
    host: str = typer.Option("127.0.0.1", help="interface to bind (127.0.0.1: this machine)"),
    port: int = typer.Option(DEFAULT_PORT, help="TCP port (0: any free port)"),
    model: str = typer.Option("champion", help="registry alias or version of both models"),
    robot: str | None = typer.Option(
        None, "--robot", help="also stream every session to Pepper: tcp://host:9559"),
    lead_steps: int = typer.Option(1, help="0.4 s motion steps sent ahead of playback"),
) -> None:
    """Serve live motion: a WebSocket session per conversation, a page at /, POST /motion."""
    import uvicorn

    from storage_schemas.core.settings import Settings, apply_offline_env
    from tasks.motion.champion import load_registered_model
    from tasks.serve.app import Models, ServiceConfig, create_app
    from tasks.serve.robot import NaoqiStream
    from tasks.serve.session import SessionConfig

    apply_offline_env()
    settings = Settings.from_env()
    speaking = load_registered_model(settings, "speaking", model)
    listening = load_registered_model(settings, "listening", model)
    models = Models(speaking.generator, listening.generator, speaking.label, listening.label)
    bridge = NaoqiStream(robot) if robot else None
    config = ServiceConfig(session=SessionConfig(lead_steps=lead_steps))
    app = create_app(models, config, (lambda: bridge.play) if bridge else None)
    where = f"http://{host}:{port}/" if port else f"{host}, a free port (uvicorn says which)"
    console.note(f"gesturebot serve: {speaking.label} + {listening.label} on {where} "
                 "(WebSocket /session, POST /motion)")
    uvicorn.run(app, host=host, port=port, ws_max_size=config.max_message_bytes,
                log_level="info")


def register(app: typer.Typer) -> None:
    app.command()(serve)
