"""A cached rebuild's start-up: `gesturebot build` loads no training or linking library.

torch + MLflow were ~9 s of a cached rebuild's wall time on a busy box (they came in through
the build's `[train]` settings); tests/benchmarks/bench_cached_rebuild.py times the whole
command.
"""

from __future__ import annotations

import json
import subprocess
import sys

HEAVY = ("torch", "mlflow", "scipy.optimize", "gensim", "mediapipe", "sklearn")


def test_the_build_command_imports_no_training_library() -> None:
    code = ("import json, sys; import flows.cli, flows.commands, flows.build_dataset, "
            "tasks.sources.manifest; print(json.dumps(sorted(sys.modules)))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    loaded = set(json.loads(done.stdout.splitlines()[-1]))
    assert "flows.build_dataset" in loaded
    assert [name for name in HEAVY if name in loaded] == []
