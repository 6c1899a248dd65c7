"""Flows only compose (docs/architecture.md, house rule 1): every step of a flow body is a task or
a flow, so it shows up in the run, is cached, retried and logged like every other step.

The test reads each flow's body (and the helpers of its own module that the body calls) and
resolves every called name: a plain function of tasks/, storage_schemas/ or models/ called there
is work done outside any task (parsing, loading a model, reading a table) and fails the test.
Methods of the values a task returned (`future.result()`, `audio.audio_file(settings)`), classes
(records, configs), builtins and the composition helpers of flows/ are composition.
"""

from __future__ import annotations

import ast
import builtins
import importlib
import inspect
import textwrap
import types
from collections.abc import Iterator
from typing import Any

import pytest
from prefect import Flow, Task

FLOW_MODULES = ("flows.build_dataset", "flows.train", "flows.evaluate", "flows.retrain",
                "flows.synthesize", "flows.demo")
WORK_PACKAGES = ("tasks", "storage_schemas", "models")
# Composition helpers that live in tasks/: a context manager that holds the show's build slot
# around the body (the body inside it is task calls).
COMPOSITION = {"tasks.core.locks.show_build_slot"}


def _flows(module: types.ModuleType) -> list[Flow]:
    return [v for v in vars(module).values()
            if isinstance(v, Flow) and v.fn.__module__ == module.__name__]


def _resolve(node: ast.AST, scope: dict[str, Any]) -> Any:
    """The object a called expression names, if it starts at a module-level name."""
    if isinstance(node, ast.Name):
        return scope.get(node.id, getattr(builtins, node.id, None))
    if isinstance(node, ast.Attribute):
        owner = _resolve(node.value, scope)
        return None if owner is None else getattr(owner, node.attr, None)
    return None


def _qualname(obj: Any) -> str:
    return f"{getattr(obj, '__module__', '')}.{getattr(obj, '__qualname__', '')}"


def _is_work(obj: Any) -> bool:
    """A plain function of the layers that do the work (not a task, flow or class)."""
    if isinstance(obj, Task | Flow) or inspect.isclass(obj) or obj is None:
        return False
    module = getattr(obj, "__module__", "") or ""
    return callable(obj) and module.split(".")[0] in WORK_PACKAGES \
        and _qualname(obj) not in COMPOSITION


def _bodies(module: types.ModuleType) -> Iterator[tuple[str, ast.AST]]:
    """Each flow function of `module`, then the module's own helpers its flows call."""
    seen: set[str] = set()
    todo = [(f.fn.__name__, f.fn) for f in _flows(module)]
    while todo:
        name, fn = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
        yield name, tree
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
                helper = vars(module).get(node.func.id)
                if inspect.isfunction(helper) and helper.__module__ == module.__name__:
                    todo.append((helper.__name__, helper))


def work_in_flow_bodies(module_name: str) -> list[str]:
    module = importlib.import_module(module_name)
    scope = vars(module)
    found = []
    for name, tree in _bodies(module):
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                obj = _resolve(node.func, scope)
                if _is_work(obj):
                    found.append(f"{module_name}.{name}: calls {_qualname(obj)} outside a task")
    return found


@pytest.mark.parametrize("module_name", FLOW_MODULES)
def test_every_step_of_a_flow_body_is_a_task_or_a_flow(module_name: str) -> None:
    module = importlib.import_module(module_name)
    assert _flows(module), f"{module_name} defines no flow"
    found = work_in_flow_bodies(module_name)
    assert not found, "\n".join(found)


def test_the_check_finds_work_done_in_a_flow_body(tmp_path, monkeypatch) -> None:
    source = textwrap.dedent("""
        from prefect import flow, task
        from storage_schemas import layout
        from tasks.sources.manifest import ShowManifest
        from tasks.core.locks import show_build_slot

        @task
        def stage(x):
            return x

        def helper(path):
            return ShowManifest.load(path)              # work: parsing, in a helper the flow calls

        @flow
        def composed(path: str):
            with show_build_slot(None, path, 0.0, None):  # composition
                helper(path)
                value = stage(path)                     # a task
                value.bit_length() if isinstance(value, int) else None  # a result's method
                return layout.validate_id(path)         # work: a plain storage_schemas function
        """)
    (tmp_path / "flow_fixture_module.py").write_text(source)
    monkeypatch.syspath_prepend(str(tmp_path))
    found = work_in_flow_bodies("flow_fixture_module")
    assert sorted(found) == [
        "flow_fixture_module.composed: calls storage_schemas.layout.validate_id outside a task",
        "flow_fixture_module.helper: calls tasks.sources.manifest.ShowManifest.load outside a "
        "task"], found
