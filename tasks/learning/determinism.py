"""Torch's process-wide state held fixed while models are fitted or scored (paper VI-A runs).

Two trainings on the same samples must give the same model to the last bit, also when the
thread-pool task runner fits the listening and speaking models side by side in one process.
Two pieces of torch state are global to the process and were shared by those fits: the
intra-op thread count with the deterministic-algorithms switch, and the default random
generator that module initialisers draw from.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

import torch


class _TorchSettings:
    """Process-wide torch settings held fixed while any fit runs in this process.

    `torch.set_num_threads` and `torch.use_deterministic_algorithms` are global to the process.
    Each fit used to set them on entry and restore the previous values on exit, so the fit that
    finished first put the other one on the machine's default thread count in mid-training.
    The thread count decides how CPU kernels split a reduction (measured here: the sum of 1e5
    floats differs in the last bit between 1 and 2 threads), and a fit amplifies last-bit
    differences over its epochs. Now the first fit to enter sets the values and the last to
    leave restores them; a fit that asks for another thread count waits until the running ones
    are done.
    """

    def __init__(self) -> None:
        self._condition = threading.Condition()
        self._holders = 0
        self._threads = 0
        self._previous: tuple[bool, int] = (False, 1)

    @contextmanager
    def hold(self, num_threads: int) -> Iterator[None]:
        with self._condition:
            self._condition.wait_for(lambda: self._holders == 0 or self._threads == num_threads)
            if self._holders == 0:
                self._previous = (torch.are_deterministic_algorithms_enabled(),
                                  torch.get_num_threads())
                self._threads = num_threads
            self._holders += 1
            # Set on every entry: a stage outside any fit (speaker segmentation) may have
            # changed the global thread count meanwhile.
            torch.use_deterministic_algorithms(True)
            torch.set_num_threads(num_threads)
        try:
            yield
        finally:
            with self._condition:
                self._holders -= 1
                if self._holders == 0:
                    torch.use_deterministic_algorithms(self._previous[0])
                    torch.set_num_threads(self._previous[1])
                    self._condition.notify_all()


_TORCH_SETTINGS = _TorchSettings()


def deterministic(num_threads: int):
    """Deterministic torch algorithms and `num_threads` threads inside the block (a context
    manager shared by every concurrent fit of the process; restored when the last one ends)."""
    return _TORCH_SETTINGS.hold(num_threads)


# Module initialisers draw from torch's global generator, which every thread of the process
# shares: two fits started together by the thread-pool runner reseeded it under each other and
# got each other's draws (measured: test L 1.80 alone, 1.57 beside a listening fit).
_GLOBAL_RNG_LOCK = threading.Lock()


@contextmanager
def seeded_global_rng(seed: int) -> Iterator[None]:
    """The global generator seeded with `seed` for this thread alone; restored afterwards."""
    with _GLOBAL_RNG_LOCK, torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield

