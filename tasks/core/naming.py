"""Prefect run names that say what a run is about: the show, the video, the model.

A task run is named `<task>[<show>/<video_id>]` (per-video stages), `<task>[<show>]` (show
stages) or `<task>[<show>/<kind>/<method>/<learning target>]` (models), instead of Prefect's
`estimate_poses-140`; a flow run `<show>-<UTC time>`. The ids are taken from the run's parameters
by name, or from a parameter's attributes (a `Source`, a `SynthShowConfig`, a `TrainResult`, a
`ShowManifest`), so every stage gets its name from one function and none retypes it.
"""

from __future__ import annotations

import datetime as dt
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

# The ids a run name shows, in order.
NAME_FIELDS = ("show", "video_id", "kind", "method", "learning_target")
# Where else an id is found: attributes of a parameter (a Source has `video_id`, a manifest
# `name`, a SynthShowConfig `show`); model ids only from a `trained` result (a Source's `kind`
# is the kind of source, not of model).
_ATTRIBUTES = {"show": ("show", "name"), "video_id": ("video_id",)}
_MODEL_PARAMETER = "trained"


def _lookup(parameters: Mapping[str, Any], field: str) -> str | None:
    direct = parameters.get(field)
    if isinstance(direct, str) and direct:
        return direct
    candidates = [v for k, v in parameters.items() if field in _ATTRIBUTES or
                  k == _MODEL_PARAMETER]
    for value in candidates:
        if isinstance(value, str | bytes | int | float) or value is None:
            continue
        for attribute in _ATTRIBUTES.get(field, (field,)):
            found = getattr(value, attribute, None)
            if isinstance(found, str) and found:
                return found
    return None


def run_label(parameters: Mapping[str, Any]) -> str:
    """`show/video_id/kind/...`: the ids found in a run's parameters, '' when none."""
    return "/".join(v for f in NAME_FIELDS if (v := _lookup(parameters, f)))


def stage_run_name(parameters: dict[str, Any]) -> str:
    """Prefect `task_run_name` callable: `<task>[<ids>]` (prefect passes `parameters`)."""
    from prefect.runtime import task_run

    task = task_run.get_task_name() or "task"
    label = run_label(parameters)
    return f"{task}[{label}]" if label else task


def manifest_show(manifest: str | Path) -> str:
    """The show name a manifest declares (`[show] name`), else the file's stem."""
    try:
        with Path(manifest).open("rb") as handle:
            name = tomllib.load(handle).get("show", {}).get("name")
    except (OSError, tomllib.TOMLDecodeError, AttributeError):
        name = None
    return name if isinstance(name, str) and name else Path(manifest).stem


def flow_run_name() -> str:
    """Prefect `flow_run_name` callable: `<show>-<UTC yyyymmdd-hhmmss>`."""
    from prefect.runtime import flow_run

    parameters = flow_run.get_parameters()
    show = parameters.get("show")
    if not show and parameters.get("manifest"):
        show = manifest_show(parameters["manifest"])
    if not show:
        show = parameters.get("name") or parameters.get("listen_to") or "run"
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%d-%H%M%S")
    return f"{show}-{stamp}"
