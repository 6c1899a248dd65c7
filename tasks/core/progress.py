"""Progress of a long stage where users look: a Prefect progress artifact and the run log.

Rendering, pose estimation and training run for minutes. Inside a Prefect task run, a
`Progress` creates one progress artifact on the run (the UI's Artifacts tab shows its bar,
updated in place) and writes a plain log line through the run logger at most every
`log_every_s` seconds (no terminal escape codes: two stages running at once stay readable in
the worker's output and in the UI). Outside a run (plain Python, unit tests) it logs to the
standard `gesturebot` logger only.

    with Progress("poses synth-0-e000", total=n_frames, unit="frames") as progress:
        for result in results:
            progress.advance(len(result.frames))
"""

from __future__ import annotations

import logging
import threading
import time
from types import TracebackType
from typing import Any
from uuid import UUID

LOG_EVERY_S = 10.0  # a log line at most this often (and at the end)
UPDATE_EVERY_S = 2.0  # the artifact at most this often (one API call each)


def _run_logger() -> logging.Logger | logging.LoggerAdapter[Any] | None:
    try:
        from prefect.context import TaskRunContext
        from prefect.logging import get_run_logger

        if TaskRunContext.get() is None:
            return None
        return get_run_logger()
    except Exception:  # noqa: BLE001 - no run context: plain logging
        return None


class Progress:
    """Counts work done out of `total` and reports it (see the module docstring).

    Thread-safe: `advance` may be called from the callbacks of a pool.
    """

    def __init__(self, what: str, total: float, unit: str = "items",
                 log_every_s: float = LOG_EVERY_S, update_every_s: float = UPDATE_EVERY_S,
                 done: float = 0.0) -> None:
        self.what, self.total, self.unit = what, max(float(total), 0.0), unit
        self.done = float(done)
        self._log_every_s, self._update_every_s = log_every_s, update_every_s
        self._lock = threading.Lock()
        self._started = time.perf_counter()
        self._logged_at = self._updated_at = self._started
        self._run_logger = _run_logger()
        self._logger = self._run_logger or logging.getLogger("gesturebot")
        self._artifact: UUID | None = None
        if self._run_logger is not None:
            try:
                from prefect.artifacts import create_progress_artifact

                self._artifact = create_progress_artifact(self.percent,
                                                          description=self.describe())
            except Exception as exc:  # noqa: BLE001 - progress must never fail a stage
                self._logger.debug("no progress artifact for %s: %s", what, exc)

    @property
    def percent(self) -> float:
        return 100.0 if self.total == 0 else min(100.0, 100.0 * self.done / self.total)

    def describe(self, note: str = "") -> str:
        elapsed = time.perf_counter() - self._started
        rate = self.done / elapsed if elapsed > 0 and self.done else 0.0
        left = (self.total - self.done) / rate if rate > 0 else None
        eta = f", ~{left:.0f} s left" if left is not None and self.done < self.total else ""
        extra = f"; {note}" if note else ""
        return (f"{self.what}: {self.done:g}/{self.total:g} {self.unit} ({self.percent:.0f} %, "
                f"{elapsed:.0f} s{eta}){extra}")

    def advance(self, amount: float = 1.0, note: str = "") -> None:
        """`amount` more units done; reports when enough time has passed (or at the end)."""
        with self._lock:
            self.done += amount
            now = time.perf_counter()
            finished = self.done >= self.total
            if finished or now - self._logged_at >= self._log_every_s:
                self._logged_at = now
                self._logger.info("%s", self.describe(note))
            if self._artifact is not None and (finished
                                               or now - self._updated_at >= self._update_every_s):
                self._updated_at = now
                self._update(note)

    def _update(self, note: str = "") -> None:
        try:
            from prefect.artifacts import update_progress_artifact

            update_progress_artifact(self._artifact, self.percent, description=self.describe(note))
        except Exception as exc:  # noqa: BLE001 - progress must never fail a stage
            self._logger.debug("progress artifact update failed for %s: %s", self.what, exc)

    def close(self) -> None:
        """Report the final state once more (the artifact at its last value)."""
        with self._lock:
            if self._artifact is not None:
                self._update()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 trace: TracebackType | None) -> None:
        self.close()
