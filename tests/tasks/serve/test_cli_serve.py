"""`gesturebot serve` as the README starts it: champions from the registry, real HTTP."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from tasks.core import mlflow_store
from tasks.learning import registry
from tasks.learning.train import TrainConfig, model_config, train
from tests.flows.conftest import free_port, stop
from tests.models.factories import write_samples


@pytest.mark.slow
def test_gesturebot_serve_loads_both_champions_and_answers(settings, tmp_path):
    write_samples(settings)
    config = TrainConfig(model=model_config(hidden_size=16), max_epochs=2, batch_size=16,
                         progress=False)
    client = mlflow_store.client(settings)
    for kind in ("speaking", "listening"):
        trained = train(settings, "tiny", kind, "vector", "both", config)
        client.set_registered_model_alias(trained.model_name, registry.CHAMPION,
                                          trained.model_version)
    port = free_port()
    env = {**os.environ, "GESTUREBOT_DATA": settings.data_root}
    env.pop("MLFLOW_TRACKING_URI", None)  # the registry under the data root
    log = tmp_path / "serve.log"
    with log.open("wb") as out:
        process = subprocess.Popen(
            [str(Path(sys.executable).parent / "gesturebot"), "serve", "--port", str(port)],
            cwd=tmp_path, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while True:
            assert process.poll() is None, log.read_text()[-3000:]
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=2) as r:
                    health = json.loads(r.read())
                break
            except OSError:
                assert time.monotonic() < deadline, log.read_text()[-3000:]
                time.sleep(0.5)
        assert health["models"] == {"speaking": "gesturebot-speaking v1",
                                    "listening": "gesturebot-listening v1"}
    finally:
        stop(process)
