"""Two trainings on the same samples give the same test L: concurrently in one process (the
thread-pool runner fits listening and speaking side by side) and in two fresh processes."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest
import torch

from models.metrics import score
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import N_KEYPOINTS
from tasks.learning.determinism import deterministic
from tasks.learning.sample_sets import load_samples, predict_all
from tasks.learning.train import TrainConfig, fit, model_config, seeded_model
from tests.helpers import REPO_ROOT
from tests.models.factories import write_samples

CONCURRENT = TrainConfig(model=model_config(hidden_size=32), max_epochs=6, patience=50,
                         batch_size=16, progress=False)
FRESH = TrainConfig(model=model_config(hidden_size=32), max_epochs=8, patience=50,
                    batch_size=16, progress=False)


def fitted_test_L(settings: Settings, kind: str, config: TrainConfig) -> float:
    data = load_samples(settings, "tiny", kind, "vector", "both")
    model = seeded_model(kind, config)
    model.load_state_dict(fit(model, data["train"], data["val"], config).best_state)
    with deterministic(config.num_threads):
        pred = predict_all(model, data["test"])
    return score(pred, data["test"].target_steps, data["test"].step_mask, N_KEYPOINTS).L


def test_concurrent_fits_give_the_test_L_of_each_fit_alone(settings):
    write_samples(settings)
    alone = {kind: fitted_test_L(settings, kind, CONCURRENT) for kind in ("speaking",
                                                                           "listening")}
    together: dict[str, float] = {}

    def run(kind: str) -> None:
        together[kind] = fitted_test_L(settings, kind, CONCURRENT)

    previous = torch.get_num_threads()
    # The machine's default: what the first fit to finish used to restore under the other.
    torch.set_num_threads(2)
    try:
        threads = [threading.Thread(target=run, args=(kind,)) for kind in alone]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert torch.get_num_threads() == 2  # restored once the last fit left
    finally:
        torch.set_num_threads(previous)
    assert together == pytest.approx(alone, abs=1e-6, rel=0)
    assert together == alone  # in fact bit-identical


def test_models_built_in_concurrent_threads_equal_a_model_built_alone():
    config = TrainConfig(model=model_config(hidden_size=360))
    alone = seeded_model("listening", config).state_dict()
    barrier = threading.Barrier(4)
    built = []

    def build() -> None:
        barrier.wait()
        built.append(seeded_model("listening", config).state_dict())

    threads = [threading.Thread(target=build) for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert len(built) == 4
    for state in built:
        assert all(torch.equal(value, state[name]) for name, value in alone.items())


def test_a_fit_waits_for_running_fits_that_hold_another_thread_count():
    order = []
    entered = threading.Event()

    def hold_two() -> None:
        with deterministic(2):
            entered.set()
            order.append(("two", torch.get_num_threads()))
            threading.Event().wait(0.2)
            order.append(("two done", torch.get_num_threads()))

    thread = threading.Thread(target=hold_two)
    thread.start()
    entered.wait(5)
    with deterministic(1):
        order.append(("one", torch.get_num_threads()))
    thread.join()
    assert order == [("two", 2), ("two done", 2), ("one", 1)]


_FIT_SCRIPT = """
import sys
from storage_schemas.core.settings import Settings
from tests.tasks.learning.test_determinism import FRESH, fitted_test_L
print(repr(fitted_test_L(Settings(data_root=sys.argv[1]), sys.argv[2], FRESH)))
"""


@pytest.mark.slow
def test_two_fresh_processes_give_identical_test_L(settings):
    kind = "listening"
    write_samples(settings, kinds=(kind,), per_video=8)
    values = []
    for hash_seed in ("1", "2"):  # set/dict order of strings differs between the two
        env = {**os.environ, "PYTHONPATH": str(REPO_ROOT), "PYTHONHASHSEED": hash_seed}
        done = subprocess.run([sys.executable, "-c", _FIT_SCRIPT, settings.data_root, kind],
                              cwd=REPO_ROOT, env=env, capture_output=True, text=True,
                              timeout=300, check=True)
        values.append(float(done.stdout.strip().splitlines()[-1]))
    assert values[0] == values[1], values
