"""The stage cache policy: input content + config + code; a changed input recomputes."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest
from prefect import flow, task

from flows.runtime import flow_environment
from storage_schemas import get_table, io
from storage_schemas.core.errors import ConfigError, InputError
from storage_schemas.core.settings import Settings
from tasks.core import caching
from tests.storage_schemas.factories import partition_of, valid_rows


@dataclass(frozen=True)
class ToyConfig:
    scale: float = 1.0


CALLS: list[str] = []


@task(**caching.stage_cache(files=("media",), tables={"clips": ("show", "video_id")}))
def toy_stage(media: Path, show: str, video_id: str, config: ToyConfig,
              settings: Settings) -> str:
    CALLS.append(video_id)
    return f"{video_id}:{media.read_text()}:{config.scale}"


@flow
def toy_build(media: Path, video_id: str, config: ToyConfig, settings: Settings) -> list[str]:
    state = toy_stage(media, "synth", video_id, config, settings, return_state=True)
    return [state.name, state.result()]


def _write_clips(settings: Settings, n: int) -> None:
    io.write_partition("clips", valid_rows("clips", n), settings, **partition_of(
        get_table("clips")))


@pytest.fixture
def media(tmp_path: Path) -> Path:
    path = tmp_path / "episode.mp4"
    path.write_text("frames-v1")
    return path


def test_rerun_is_a_cache_hit_and_each_input_kind_invalidates(
        prefect_harness, settings: Settings, media: Path) -> None:
    video = partition_of(get_table("clips"))["video_id"]
    _write_clips(settings, 3)
    with flow_environment(settings):
        first = toy_build(media, video, ToyConfig(), settings)
        again = toy_build(media, video, ToyConfig(), settings)
        media.write_text("frames-v2")  # same path, new content
        new_file = toy_build(media, video, ToyConfig(), settings)
        new_config = toy_build(media, video, ToyConfig(scale=2.0), settings)
        _write_clips(settings, 4)  # the table partition the stage reads changed
        new_table = toy_build(media, video, ToyConfig(scale=2.0), settings)
        unchanged = toy_build(media, video, ToyConfig(scale=2.0), settings)
    assert first[0] == "Completed"
    assert again == ["Cached", first[1]]
    assert new_file == ["Completed", f"{video}:frames-v2:1.0"]
    assert new_config[0] == "Completed"
    assert new_table[0] == "Completed"
    assert unchanged[0] == "Cached"
    results = Path(settings.data_root) / "prefect-results"
    assert any(results.iterdir()), "persisted results belong under the data root"


def test_code_version_covers_the_whole_stage_module() -> None:
    policy = caching.CodeVersion(modules=("tasks.core.splits",))
    key = policy.compute_key(None, {}, {})  # type: ignore[arg-type]
    assert key == caching.CodeVersion(modules=("tasks.core.splits",)).compute_key(
        None, {}, {})  # type: ignore[arg-type]
    assert key != caching.CodeVersion(modules=("storage_schemas.core.errors",)).compute_key(
        None, {}, {})  # type: ignore[arg-type]


def test_canonical_hashes_dataclasses_by_field_and_rejects_opaque_objects() -> None:
    assert caching.canonical(ToyConfig(2.0)) == {
        "__type__": f"{ToyConfig.__module__}.ToyConfig", "scale": 2.0}
    assert caching.canonical({"b": (1, Path("/x")), "a": None}) == {"a": None, "b": [1, "/x"]}
    with pytest.raises(ConfigError, match="cannot hash a task input of type object"):
        caching.canonical(object())


def test_file_hash_names_a_missing_input(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="does not exist"):
        caching.file_sha256(tmp_path / "gone.mp4")


def test_table_content_needs_the_settings_parameter() -> None:
    policy = caching.TableContent(tables={"clips": ("show",)})
    with pytest.raises(ConfigError, match="needs the task's Settings"):
        policy.compute_key(None, {"show": "synth"}, {})  # type: ignore[arg-type]
