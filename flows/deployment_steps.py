"""Prefect pull steps for gesturebot deployments: run the flows of the installed gesturebot.

A deployment holds no path of the machine that registered it (infra/prefect.yaml). On the
worker, `use_installed_project` changes into the project folder of the gesturebot installed in
the worker's environment (a checkout installed with `pip install -e .`, or the image's copy), so
the module entrypoints (`flows.build_dataset.build_dataset`) and the relative manifest paths
(`infra/shows/synth.toml`) resolve on whichever machine runs the flow.
"""

from __future__ import annotations

import os
from pathlib import Path

import flows
from storage_schemas.core.errors import ConfigError


def project_root() -> Path:
    """The folder of the installed gesturebot project (holds flows/ and infra/shows/)."""
    return Path(flows.__file__).resolve().parents[1]


def use_installed_project() -> dict[str, str]:
    """Pull step: work in the installed project's folder; returns it as the step's output."""
    root = project_root()
    if not (root / "infra" / "shows").is_dir():
        raise ConfigError(
            f"the gesturebot installed at {root} has no infra/shows/: install the project "
            "from a checkout (`pip install -e .`, `make setup`) on every worker")
    os.chdir(root)
    return {"directory": str(root)}
