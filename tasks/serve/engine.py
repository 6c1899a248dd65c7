"""The step engine of a live service: every session's due steps, computed together off the loop.

The seq2seq models (paper V) make one 0.4 s step per call. On a CPU a call costs mostly the
fixed overhead of its LSTM-cell operations, not their arithmetic, so 50 conversations making
their steps one call each saturate a core long before the arithmetic does. The engine instead,
every `tick_s` (and at once when a robot turn's first word arrives):

1. asks each session for the steps it is due (`Session.plan`: window bookkeeping and the model
   inputs; on the event loop, cheap), planning `tick_s` ahead so that no step is made later
   than `lead_steps` before its playback; at most `max_batch_steps` per tick (the others
   next, in turn), and a step whose playback is already over is skipped, not made, so an
   overloaded engine falls behind by whole skipped steps instead of ever-longer batches;
2. on one worker thread, computes all their model requests in one batched call per model
   (`MotionGenerator.last_steps`), then finishes each session's steps in order (blending,
   Pepper retargeting and velocity limits: `Session.finish`);
3. hands each session its steps back on the event loop (`emit`), where they wait in the
   session's bounded outbox for its client.

The event loop itself only moves messages, so WebSocket keepalive pings, new connections and
slow clients never wait for the models. A session whose steps fail is closed alone, with the
reason; the others go on.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from tasks.serve.session import SPEAKING, STEP_S, Session, Step, StepPlan

log = logging.getLogger(__name__)


@dataclass
class _Entry:
    session: Session
    clock: Callable[[], float]  # the session's time now, seconds
    emit: Callable[[list[Step]], None]  # its finished steps, on the event loop
    fail: Callable[[BaseException], None]  # its steps could not be made


Work = list[tuple[int, _Entry, list[StepPlan]]]


class StepEngine:
    """Batches the due steps of all registered sessions, one tick at a time."""

    def __init__(self, tick_s: float = 0.05, max_batch_steps: int = 64,
                 history: int = 4096) -> None:
        if tick_s <= 0 or max_batch_steps < 1:
            raise ValueError("StepEngine: tick_s > 0 seconds and max_batch_steps >= 1")
        self.tick_s = tick_s
        self.max_batch_steps = max_batch_steps
        self._turn = 0
        self._entries: dict[int, _Entry] = {}
        self._next_key = 0
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="gesturebot-steps")
        self._wake: asyncio.Event | None = None
        self._task: asyncio.Task[None] | None = None
        self._waiters: list[asyncio.Future[None]] = []
        self._urgent_wake = self._full_wake = False
        self.batch_ms: deque[float] = deque(maxlen=history)  # wall time of recent batches
        self.batch_sizes: deque[int] = deque(maxlen=history)
        self.steps = 0

    # --- sessions ----------------------------------------------------------------------------

    def add(self, session: Session, clock: Callable[[], float],
            emit: Callable[[list[Step]], None], fail: Callable[[BaseException], None]) -> int:
        """Register a session (inside the running event loop); its key for `remove`."""
        self._start()
        key = self._next_key
        self._next_key += 1
        self._entries[key] = _Entry(session, clock, emit, fail)
        return key

    def remove(self, key: int) -> None:
        self._entries.pop(key, None)

    @property
    def sessions(self) -> int:
        return len(self._entries)

    def wake(self, urgent: bool = False) -> None:
        """Make the due steps now instead of at the next tick. `urgent`: a robot turn has
        started; unless a full tick is also asked for, that tick makes only the steps of the
        sessions whose turn starts (first motion does not wait for everyone's batch)."""
        if urgent:
            self._urgent_wake = True
        else:
            self._full_wake = True
        if self._wake is not None:
            self._wake.set()

    async def settle(self) -> None:
        """Wait until a tick that starts after this call has handed out its steps."""
        self._start()
        waiter = asyncio.get_running_loop().create_future()
        self._waiters.append(waiter)
        self.wake()
        await waiter

    def stats(self) -> dict[str, Any]:
        batches = np.asarray(self.batch_ms)
        sizes = np.asarray(self.batch_sizes)
        out: dict[str, Any] = {"sessions": self.sessions, "steps": self.steps,
                               "tick_s": self.tick_s}
        if batches.size:
            out |= {"batch_ms_p50": round(float(np.percentile(batches, 50)), 2),
                    "batch_ms_p99": round(float(np.percentile(batches, 99)), 2),
                    "batch_steps_mean": round(float(sizes.mean()), 2)}
        return out

    def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            self._task = None
        self._executor.shutdown(wait=False, cancel_futures=True)

    # --- the loop ----------------------------------------------------------------------------

    def _start(self) -> None:
        if self._task is None or self._task.done():
            self._wake = asyncio.Event()
            self._task = asyncio.get_running_loop().create_task(self._run(),
                                                                name="gesturebot-steps")

    async def _run(self) -> None:
        assert self._wake is not None
        loop = asyncio.get_running_loop()
        while True:
            timed_out = False
            try:
                await asyncio.wait_for(self._wake.wait(), self.tick_s)
            except TimeoutError:
                timed_out = True
            self._wake.clear()
            urgent_only = self._urgent_wake
            waiters: list[asyncio.Future[None]] = []
            if urgent_only and (self._full_wake or timed_out):
                # a robot turn starts while a full tick is due: its first motion goes alone
                # first (a small batch), everyone's tick (and any `settle`) right after
                self._wake.set()
                self._full_wake, self._urgent_wake = True, False
            else:
                self._urgent_wake = self._full_wake = False
                waiters, self._waiters = self._waiters, []
            try:
                work = self._plan(urgent_only)
                if work:
                    results = await loop.run_in_executor(self._executor, self._compute, work)
                    for key, entry, steps in results:
                        if key in self._entries and steps:
                            entry.emit(steps)
            except asyncio.CancelledError:
                raise
            except Exception:  # a bug in the engine itself: log it, keep serving
                log.exception("step engine tick failed")
            finally:
                for waiter in waiters:
                    if not waiter.done():
                        waiter.set_result(None)

    def _plan(self, urgent_only: bool = False) -> Work:
        """Each session's due steps, at most `max_batch_steps` in all: sessions left out
        (taken in turn, so none waits twice) are planned at once in the next tick. Sessions
        whose robot turn starts come first."""
        work: Work = []
        entries = list(self._entries.items())
        urgent = [(k, e) for k, e in entries if e.session.urgent]
        if urgent_only:
            entries = urgent
        if not entries:
            return work
        first = self._turn % len(entries)
        # a robot turn that starts goes first: its first motion never waits for a later batch
        ordered = urgent + [(k, e) for k, e in entries[first:] + entries[:first]
                            if not e.session.urgent]
        n = 0
        for i, (key, entry) in enumerate(ordered):
            if n >= self.max_batch_steps:  # the rest next, from the first left out
                if i >= len(urgent) and not urgent_only:
                    self._turn = [k for k, _ in entries].index(key)
                self.wake()
                break
            try:
                plans = entry.session.plan(entry.clock(), ahead_s=min(self.tick_s, STEP_S),
                                           skip_late=True)
            except Exception as exc:  # noqa: BLE001 - one session's failure is its own
                self._fail(key, entry, exc)
                continue
            if plans:
                work.append((key, entry, plans))
                n += len(plans)
        return work

    def _fail(self, key: int, entry: _Entry, exc: BaseException) -> None:
        log.error("session steps failed: %s", exc, exc_info=exc)
        self._entries.pop(key, None)
        entry.fail(exc)

    def _compute(self, work: Work) -> list[tuple[int, _Entry, list[Step]]]:
        """On the worker thread: one batched model call per model, then each session's
        steps finished in order. If the batch fails, each session is tried alone so that
        only the failing one is closed."""
        started = time.perf_counter()
        try:
            features = _batched_features(work)
        except Exception:  # noqa: BLE001 - find the session at fault
            features = {}
            for i, item in enumerate(work):
                try:
                    features |= {(i, j): f for (_, j), f in _batched_features([item]).items()}
                except Exception as exc:  # noqa: BLE001
                    self._call_fail(item[0], item[1], exc)
        results = []
        for i, (key, entry, plans) in enumerate(work):
            if (i, 0) not in features:
                continue
            try:
                steps = [entry.session.finish(plan, features[i, j])
                         for j, plan in enumerate(plans)]
            except Exception as exc:  # noqa: BLE001
                self._call_fail(key, entry, exc)
                continue
            results.append((key, entry, steps))
        elapsed = (time.perf_counter() - started) * 1e3
        n = sum(len(plans) for _, _, plans in work)
        self.batch_ms.append(elapsed)
        self.batch_sizes.append(n)
        self.steps += n
        return [(key, entry, [dataclasses.replace(s, compute_ms=elapsed / n, batch_ms=elapsed,
                                                  batch_steps=n) for s in steps])
                for key, entry, steps in results]

    def _call_fail(self, key: int, entry: _Entry, exc: BaseException) -> None:
        # from the worker thread: the registry and the session's state live on the loop
        loop = self._task.get_loop() if self._task is not None else None
        if loop is not None:
            loop.call_soon_threadsafe(self._fail, key, entry, exc)


def _batched_features(work: Work) -> dict[tuple[int, int], np.ndarray]:
    """(work item, plan) -> the model's (360,) step, one `last_steps` call per model."""
    groups: dict[int, tuple[Any, list[tuple[int, int, StepPlan]]]] = {}
    for i, (_, entry, plans) in enumerate(work):
        for j, plan in enumerate(plans):
            generator = entry.session.speaking if plan.mode == SPEAKING else \
                entry.session.listening
            groups.setdefault(id(generator), (generator, []))[1].append((i, j, plan))
    out: dict[tuple[int, int], np.ndarray] = {}
    for generator, items in groups.values():
        steps = generator.last_steps([plan.request for _, _, plan in items])
        out |= {(i, j): step for (i, j, _), step in zip(items, steps, strict=True)}
    return out
