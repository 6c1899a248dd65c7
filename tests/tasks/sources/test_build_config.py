"""One build config per show: every stage setting in the manifest, `--set`, `--print-config`."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from storage_schemas.core.errors import ConfigError
from storage_schemas.core.settings import ENV_VARS
from tasks.core.config_fields import settable_fields
from tasks.sources.build_config import (
    RECOMMENDED_LEARNING_RATE,
    SECTIONS,
    SET_ELSEWHERE,
    BuildConfig,
    parse_assignments,
)
from tasks.sources.manifest import ShowManifest
from tests.helpers import REPO_ROOT

HEAD = """[show]
name = "demo"
host = "H"
host_side = "left"
[host_enrollment]
generated = true
[[sources]]
synth = { episodes = 1 }
"""

# One non-default value in every section (and every nested table) of the build config.
EVERY_SECTION = """
[download]
max_filesize_mb = 512.0
[segmentation]
min_clip_s = 0.5
[asr]
backend = "faster-whisper"
model_dir = "models/whisper"
[pose]
workers = 1
[pose.estimator]
num_poses = 3
model_path = "models/pose.task"
[pose.tracking]
max_gap_frames = 9
[pose.filters]
min_motion = 0.1
[normalize]
min_visibility = 0.4
[split]
train = 0.7
val = 0.2
test = 0.1
[word_vectors]
epochs = 5
pretrained_path = "vectors.kv"
[samples]
stride_frames = 35
[train]
max_epochs = 7
[train.model]
num_layers = 2
"""


def load(tmp_path: Path, text: str, overrides: tuple[str, ...] = ()) -> ShowManifest:
    path = tmp_path / "show.toml"
    path.write_text(text)
    return ShowManifest.load(path, overrides=overrides)


def test_one_manifest_sets_every_stage_setting(tmp_path: Path) -> None:
    config = load(tmp_path, HEAD + EVERY_SECTION).config
    assert config.download.max_filesize_mb == 512.0
    assert config.segmentation.min_clip_s == 0.5
    assert config.asr.backend == "faster-whisper"
    assert config.asr.model_dir == str(tmp_path / "models" / "whisper")  # relative to it
    assert config.pose.workers == 1 and config.pose.estimator.num_poses == 3
    assert config.pose.estimator.model_path == str(tmp_path / "models" / "pose.task")
    assert config.pose.tracking.max_gap_frames == 9 and config.pose.filters.min_motion == 0.1
    assert config.normalize.min_visibility == 0.4
    assert config.word_vectors.epochs == 5
    assert config.word_vectors.pretrained_path == str(tmp_path / "vectors.kv")
    assert config.samples.stride_frames == 35
    assert config.train.max_epochs == 7 and config.train.model.num_layers == 2
    # the one split reaches every stage that splits videos
    assert config.split.train == 0.7
    assert config.word_vectors.split == config.samples.split == config.split
    # what the manifest leaves out keeps the default
    assert config.pose.chunk_s == BuildConfig().pose.chunk_s
    assert config.train.learning_rate == RECOMMENDED_LEARNING_RATE
    assert set(SECTIONS) == {"download", "segmentation", "asr", "pose", "normalize", "split",
                             "word_vectors", "samples", "train"}


@pytest.mark.parametrize(("section", "message"), [
    ('[pose]\nworkers = "two"', r"show.toml \[pose\] workers='two': must be a whole number"),
    ("[pose.filters]\nmin_motion = true", r"show.toml \[pose.filters\] min_motion=True"),
    ("[pose]\nestimator = 3", r"show.toml \[pose\] estimator=3: must be a table"),
    ("[train]\nlearning_rate = -1.0", r"show.toml \[train\]: .*learning_rate must be > 0"),
    ("[train.model]\nhidden = 3", r"show.toml \[train.model\]: unknown settings \['hidden'\]"),
    ("[split]\ntrain = 0.5", r"show.toml \[split\]: split fractions"),
    ("[samples]\nsplit = { train = 1.0 }", r"\[samples\] split: the split is set once"),
    ("[word_vectors]\noov_policy = 3", r"\[word_vectors\] oov_policy=3: must be a string"),
    ('[asr]\nbackend = "whisper.cpp"', r"\[asr\]: asr backend 'whisper.cpp' is unknown"),
    ("[download]\ndeadline_s = inf", r"\[download\] deadline_s=inf: .*finite"),
    ("<top>train = 3", r"show.toml: `train` must be a table"),
    ("[pose]\nworkerz = 1", r"\[pose\]: unknown settings \['workerz'\]; known: .*workers"),
])
def test_every_section_names_file_and_field(tmp_path: Path, section: str, message: str) -> None:
    text = section.removeprefix("<top>") + "\n" + HEAD if section.startswith("<top>") \
        else HEAD + section
    with pytest.raises(ConfigError, match=message):
        load(tmp_path, text)


def test_overrides_apply_over_the_manifest(tmp_path: Path) -> None:
    shown = load(tmp_path, HEAD + EVERY_SECTION,
                 ("pose.workers=3", "pose.filters.min_motion=0.2", "train.learning_rate=0.01",
                  "asr.language=de", "split.salt=other"))
    config = shown.config
    assert config.pose.workers == 3 and config.pose.filters.min_motion == 0.2
    assert config.pose.estimator.num_poses == 3  # the manifest's other values stay
    assert config.train.learning_rate == 0.01 and config.asr.language == "de"
    assert config.samples.split.salt == config.word_vectors.split.salt == "other"
    for bad, message in [("pose.workers=x", r"--set \[pose\] workers='x': must be a whole"),
                         ("workers=1", "write section.field=value"),
                         ("nope.a=1", "unknown section 'nope'"),
                         ("pose.workerz=1", r"unknown settings \['workerz'\]")]:
        with pytest.raises(ConfigError, match=message):
            load(tmp_path, HEAD, (bad,))
    assert parse_assignments(["pose.estimator.num_poses=2"]) == {
        "pose": {"estimator": {"num_poses": 2}}}


def test_each_kind_may_train_with_its_own_settings(tmp_path: Path) -> None:
    text = HEAD + """
[train]
learning_rate = 0.002
[train.speaking]
teacher_forcing = 1.0
[train.speaking.model]
word_timing = true
"""
    train = load(tmp_path, text).config.train
    speaking, listening = train.for_kind("speaking"), train.for_kind("listening")
    assert speaking.learning_rate == listening.learning_rate == 0.002  # from [train]
    assert speaking.teacher_forcing == 1.0 and speaking.model.word_timing
    assert listening.teacher_forcing == 0.0 and not listening.model.word_timing
    assert listening.speaking is None and speaking.speaking is None
    # --set on [train] reaches every kind; on [train.speaking] only that kind
    train = load(tmp_path, text, ("train.max_epochs=5", "train.speaking.patience=3",
                                  "train.model.hidden_size=64")).config.train
    assert train.for_kind("speaking").max_epochs == train.for_kind("listening").max_epochs == 5
    assert train.for_kind("speaking").patience == 3 and train.for_kind("listening").patience == 20
    assert train.for_kind("speaking").model.hidden_size == 64
    assert train.for_kind("speaking").model.word_timing  # the manifest's value stays
    # a default with its own speaking settings: a manifest's [train] still reaches speaking
    base = BuildConfig(train=BuildConfig().train.with_kind("speaking", teacher_forcing=1.0))
    read = BuildConfig.from_tables({"train": {"max_epochs": 7}}, "m.toml", base=base).train
    assert read.for_kind("speaking").max_epochs == read.for_kind("listening").max_epochs == 7
    assert read.for_kind("speaking").teacher_forcing == 1.0
    assert read.for_kind("listening").teacher_forcing == 0.0
    again = load(tmp_path, HEAD + load(tmp_path, text).config.to_toml()).config
    assert again == load(tmp_path, text).config  # printed, it reads back the same
    for bad, message in [("[train.speaking.speaking]\nseed = 1", "per-kind settings of its own"),
                         ("[train.listening]\nlearning_rate = 'x'",
                          r"\[train.listening\] learning_rate='x': must be a number"),
                         ("[train.speaking]\nepochs = 3", r"unknown settings \['epochs'\]")]:
        with pytest.raises(ConfigError, match=message):
            load(tmp_path, HEAD + bad)


def test_printed_config_is_a_manifest_that_gives_the_same_config(tmp_path: Path) -> None:
    config = load(tmp_path, HEAD + EVERY_SECTION).config
    printed = config.to_toml()
    tables = tomllib.loads(printed)
    assert list(tables) == list(SECTIONS)
    again = load(tmp_path, HEAD + printed).config
    assert again == config


def test_every_config_field_is_printed() -> None:
    printed = BuildConfig().to_toml()
    for section in SECTIONS:
        for name in settable_fields(type(getattr(BuildConfig(), section))):
            if section in ("word_vectors", "samples") and name == "split":
                continue
            if name in SET_ELSEWHERE.get(section, ()):  # [show] guests, not [segmentation]
                assert f"\n{name} = " not in printed.split(f"[{section}]")[1].split("\n[")[0]
                continue
            assert f"\n{name} = " in printed or f"# {name} = (unset)" in printed \
                or f"[{section}.{name}]" in printed, (section, name)


def test_cli_prints_the_config_with_overrides_and_refuses_bad_ones() -> None:
    synth = REPO_ROOT / "infra" / "shows" / "synth.toml"
    run = [sys.executable, "-m", "flows.cli", "build", str(synth)]
    env = {**os.environ, "GESTUREBOT_DATA": "/nonexistent/never-made"}
    done = subprocess.run([*run, "--print-config", "--set", "pose.workers=1"], cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    tables = tomllib.loads(done.stdout)
    assert tables["pose"]["workers"] == 1
    assert tables["segmentation"]["max_clip_s"] == 20.0  # from synth.toml
    assert tables["train"]["learning_rate"] == RECOMMENDED_LEARNING_RATE
    bad = subprocess.run([*run, "--set", "pose.workers=many"], cwd=REPO_ROOT,
                         capture_output=True, text=True, timeout=300, env=env)
    assert bad.returncode == 1 and "Traceback" not in bad.stderr
    assert "--set [pose] workers='many': must be a whole number" in bad.stderr
    assert not Path("/nonexistent/never-made").exists()


def test_shipped_manifests_and_the_demo_train_with_the_recommended_rate(tmp_path: Path) -> None:
    from flows.demo import DemoConfig, write_manifest
    from storage_schemas.core.settings import Settings

    weekly = ShowManifest.load(REPO_ROOT / "infra" / "shows" / "synth.toml")  # retrain/weekly
    assert weekly.config.train.learning_rate == RECOMMENDED_LEARNING_RATE
    demo = ShowManifest.load(write_manifest(DemoConfig(max_epochs=9),
                                            Settings(data_root=str(tmp_path))))
    assert demo.config.train.learning_rate == RECOMMENDED_LEARNING_RATE
    assert demo.config.train.max_epochs == 9 and demo.config.train.progress is False
    for config in (weekly.config.train, demo.config.train):  # the recommended speaking variant
        speaking, listening = config.for_kind("speaking"), config.for_kind("listening")
        assert speaking.model.role_input and not listening.model.role_input
        assert speaking.learning_rate == listening.learning_rate == RECOMMENDED_LEARNING_RATE
    assert demo.config.train.for_kind("speaking").max_epochs == 9  # the demo's [train] reaches it


def _is_environ(node: ast.AST) -> bool:
    return isinstance(node, ast.Attribute) and node.attr == "environ" and \
        isinstance(node.value, ast.Name) and node.value.id == "os"


def _reads_environment(tree: ast.AST) -> list[int]:
    """Lines that read a variable: os.getenv(...), os.environ.get(...), os.environ[...] read,
    `... in os.environ`. Setting a variable or handing the whole environment to a child
    process is not reading a setting."""
    def reads(node: ast.AST) -> bool:
        getenv = isinstance(node, ast.Attribute) and node.attr == "getenv" and \
            isinstance(node.value, ast.Name) and node.value.id == "os"
        method = isinstance(node, ast.Attribute) and _is_environ(node.value) and \
            node.attr in ("get", "pop", "setdefault", "items", "keys", "values")
        item = isinstance(node, ast.Subscript) and _is_environ(node.value) and \
            isinstance(node.ctx, ast.Load)
        member = isinstance(node, ast.Compare) and any(_is_environ(c) for c in node.comparators)
        return getenv or method or item or member

    lines = [node.lineno for node in ast.walk(tree) if reads(node)]
    return lines


def test_environment_is_read_in_one_place_and_every_variable_is_documented() -> None:
    readers = {}
    for package in ("flows", "tasks", "storage_schemas", "models"):
        for path in (REPO_ROOT / package).rglob("*.py"):
            found = _reads_environment(ast.parse(path.read_text()))
            if found:
                readers[str(path.relative_to(REPO_ROOT))] = found
    assert set(readers) <= {"storage_schemas/core/settings.py"}, readers
    readme = (REPO_ROOT / "README.md").read_text()
    for name in ENV_VARS:
        assert f"`{name}`" in readme, f"{name} is not in the README's Settings table"


def test_docs_manifest_reference_is_generated_from_the_configs() -> None:
    from tasks.sources.build_config import DOC_PATH, documented

    text = DOC_PATH.read_text()
    assert documented(text) == text, (
        "docs/manifest.md is out of date: run python -m tasks.sources.build_config --write-docs")
    for section in SECTIONS:
        assert f"### `[{section}]`" in text
