"""The live gesture service: sessions, the FastAPI app, robot bridges (tasks/serve/app.py)."""
