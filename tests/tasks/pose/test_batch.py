"""Running ranges over worker processes: order, pool reuse, a dead worker, the decode thread."""

from __future__ import annotations

import os
from concurrent.futures.process import BrokenProcessPool

import pytest

from tasks.pose.batch import RangeJob, prefetch, run_jobs
from tasks.pose.decode import FrameRange
from tasks.pose.estimator import EstimatorConfig
from tests.tasks.pose.fakes import dying_estimate, fake_estimate

JOBS = [RangeJob("unused.mp4", r, EstimatorConfig(), "unused.task")
        for r in (FrameRange(0, 10), FrameRange(10, 60), FrameRange(60, 65))]


def test_results_in_job_order_from_a_reused_pool() -> None:
    first = run_jobs(JOBS, 2, estimate=fake_estimate)
    assert [r.job for r in first] == JOBS
    assert [r.frames[0] for r in first] == [0, 10, 60]
    again = run_jobs(JOBS, 2, estimate=fake_estimate)
    pids = {r.pid for r in first}
    assert os.getpid() not in pids and {r.pid for r in again} <= pids  # same warm workers


def test_one_worker_runs_in_process() -> None:
    seen = []
    results = run_jobs(JOBS, 1, on_done=seen.append, estimate=fake_estimate)
    assert {r.pid for r in results} == {os.getpid()} and seen == results


def test_a_dead_worker_fails_the_call_and_the_next_call_works() -> None:
    with pytest.raises(BrokenProcessPool):
        run_jobs(JOBS, 2, estimate=dying_estimate)
    assert len(run_jobs(JOBS, 2, estimate=fake_estimate)) == 3


def test_prefetch_passes_items_and_errors_through() -> None:
    assert list(prefetch(iter(range(20)), depth=3)) == list(range(20))

    def broken():
        yield 1
        raise ValueError("decoder broke")

    with pytest.raises(ValueError, match="decoder broke"):
        list(prefetch(broken()))
    early = prefetch(iter(range(1000)), depth=2)
    assert next(early) == 0
    early.close()  # the producer thread stops instead of blocking on a full queue


def test_a_redetection_that_finds_no_one_pauses() -> None:
    """A one-person shot: after a re-detection that adds no one, the next `redetect_pause`
    frames are not re-detected; while it finds the lost person, every frame is."""
    import numpy as np

    from tasks.pose.batch import Redetection
    from tasks.pose.estimator import Detections, EstimatorConfig
    from tests.tasks.pose.fakes import frame, person

    class Image:
        calls: list[int] = []

        def estimate(self, rgb: np.ndarray, timestamp_ms: int) -> Detections:
            k = round(timestamp_ms * 25 / 1000)
            self.calls.append(k)
            return frame(person(0.3), person(0.7)) if k < 10 else frame(person(0.3))

    image = Image()
    redetect = Redetection(image, EstimatorConfig(redetect_pause=5))  # type: ignore[arg-type]
    rgb = np.zeros((36, 64, 3), np.uint8)
    counts = [redetect(k, rgb, frame(person(0.3))).count for k in range(25)]
    assert counts == [2] * 10 + [1] * 15
    assert image.calls == [*range(11), 16, 22]
    assert redetect.redetected == 10 and redetect.tried == 13
    # off: nothing re-detected
    assert Redetection(None, EstimatorConfig())(0, rgb, frame(person(0.3))).count == 1
