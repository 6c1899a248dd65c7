"""The stage cache contract: config + content read + import-closure code + package versions;
a record whose outputs are gone or changed is a miss (real Prefect, real Delta tables)."""

from __future__ import annotations

import json
import shutil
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
CLIPS = partition_of(get_table("clips"))
WORDS = partition_of(get_table("words"))


@task(**caching.stage_cache(files=("media",), tables={"clips": ("show", "video_id")}))
def toy_stage(media: Path, show: str, video_id: str, config: ToyConfig,
              settings: Settings) -> str:
    CALLS.append(video_id)
    return f"{video_id}:{media.read_text()}:{config.scale}"


@flow
def toy_build(media: Path, video_id: str, config: ToyConfig, settings: Settings) -> list[str]:
    state = toy_stage(media, "synth", video_id, config, settings, return_state=True)
    return [state.name, state.result()]


@task(**caching.stage_cache(tables={"clips": ("show", "video_id")}))
def toy_writer(show: str, video_id: str, settings: Settings) -> io.WriteResult:
    """Reads clips, writes words: an output the cache record must check."""
    CALLS.append(f"write:{video_id}")
    n = io.read("clips", settings, show=show, video_id=video_id).height
    return io.write_partition("words", valid_rows("words", n), settings, show=show,
                              video_id=video_id)


@flow
def toy_writer_build(settings: Settings) -> str:
    return toy_writer(CLIPS["show"], CLIPS["video_id"], settings, return_state=True).name


def _write_clips(settings: Settings, n: int) -> None:
    io.write_partition("clips", valid_rows("clips", n), settings, **CLIPS)


@pytest.fixture
def media(tmp_path: Path) -> Path:
    path = tmp_path / "episode.mp4"
    path.write_text("frames-v1")
    return path


def test_rerun_is_a_cache_hit_and_each_input_kind_invalidates(
        prefect_harness, settings: Settings, media: Path) -> None:
    video = CLIPS["video_id"]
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


def test_a_hit_whose_output_is_missing_or_changed_reruns_and_restores_it(
        prefect_harness, settings: Settings) -> None:
    _write_clips(settings, 3)
    with flow_environment(settings):
        first = toy_writer_build(settings)
        hit = toy_writer_build(settings)
        written = io.read("words", settings, **WORDS)
        io.delete_partition("words", settings, **WORDS)          # the output went away
        after_delete = toy_writer_build(settings)
        restored = io.read("words", settings, **WORDS)
        io.write_partition("words", valid_rows("words", 1), settings, **WORDS)  # overwritten
        after_change = toy_writer_build(settings)
        again = toy_writer_build(settings)
    assert [first, hit, after_delete, after_change, again] == [
        "Completed", "Cached", "Completed", "Completed", "Cached"]
    assert restored.sort("clip_id", "word_index").equals(written.sort("clip_id", "word_index"))
    assert io.read("words", settings, **WORDS).height == 3


def test_a_copied_data_root_has_the_same_keys_and_its_records_hit(
        prefect_harness, settings: Settings, tmp_path: Path) -> None:
    _write_clips(settings, 3)
    with flow_environment(settings):
        assert toy_writer_build(settings) == "Completed"
    copy = Settings(data_root=str(tmp_path / "elsewhere" / "data"))
    shutil.copytree(settings.data_root, copy.data_root)
    with flow_environment(copy):
        assert toy_writer_build(copy) == "Cached"


def test_the_key_holds_no_absolute_path(settings: Settings, media: Path) -> None:
    inside = Path(settings.data_root) / "media" / "a.npy"
    inside.parent.mkdir(parents=True)
    inside.write_text("x")
    policy = caching.stage_cache_policy(files=("media",))
    payload = policy.key_payload(toy_stage.fn.__module__, {
        "media": str(inside), "other_path": str(inside), "settings": settings,
        "config": ToyConfig()})
    text = json.dumps(payload)
    assert settings.data_root not in text
    assert "<data root>/media/a.npy" in text  # a path parameter is kept relative to the root
    assert payload["files"]["media"] == caching.file_sha256(inside)


def test_code_is_the_import_closure_of_the_stage_module() -> None:
    samples = caching.import_closure("tasks.learning.samples")
    assert {"tasks.core.splits", "tasks.gesture.packing", "tasks.learning.word_vectors",
            "storage_schemas.samples", "storage_schemas.core.ids", "tasks", "tasks.learning",
            } <= set(samples.modules)
    assert "gensim" in samples.third_party
    decode = caching.import_closure("tasks.audio.decode")
    assert "tasks.core.splits" not in decode.modules
    assert "tasks.learning.samples" not in decode.modules
    assert "av" in caching.package_versions(decode.third_party) or \
        "av" in decode.third_party
    # a package __init__ that re-exports every stage does not pull them into a submodule's code
    episode = caching.import_closure("tasks.sources.synth_show.episode")
    assert "tasks.sources.synth_show" in episode.modules  # its source, as a parent
    assert "tasks.audio.speakers.stage" not in episode.modules
    pose = caching.code_fingerprint("tasks.pose.stage")
    assert {"mediapipe", "numpy"} <= set(pose["packages"])
    assert "polars" not in pose["packages"]  # moves data, does not change results


def test_editing_a_module_changes_exactly_the_code_of_the_stages_importing_it(
        monkeypatch: pytest.MonkeyPatch) -> None:
    before = {m: caching.code_version(m) for m in ("tasks.learning.samples",
                                                    "tasks.gesture.normalize",
                                                    "tasks.audio.decode", "tasks.pose.stage")}
    original = caching.read_source

    def edited(path: Path) -> bytes:
        extra = b"\n# edited\n" if path.as_posix().endswith("tasks/core/splits.py") else b""
        return original(path) + extra

    monkeypatch.setattr(caching, "read_source", edited)
    after = {m: caching.code_version(m) for m in before}
    assert after["tasks.learning.samples"] != before["tasks.learning.samples"]
    assert after["tasks.gesture.normalize"] != before["tasks.gesture.normalize"]
    assert after["tasks.audio.decode"] == before["tasks.audio.decode"]
    assert after["tasks.pose.stage"] == before["tasks.pose.stage"]


def test_parsed_imports_persist_per_source_content(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """The imports of each source are parsed once per content and kept in
    $GESTUREBOT_CACHE/code-imports.json; an edit is a new entry; a broken memo is ignored."""
    monkeypatch.setenv("GESTUREBOT_CACHE", str(tmp_path))
    monkeypatch.setattr(caching, "_IMPORTS", {})
    monkeypatch.setattr(caching, "_IMPORTS_STATE", {"loaded": False, "dirty": False})
    memo = tmp_path / "code-imports.json"
    memo.write_text("{not json")
    caching._import_closure.cache_clear()
    expected = caching._import_closure("tasks.audio.decode")
    stored = json.loads(memo.read_text())
    source = caching._module_file("tasks.audio.decode").read_bytes()
    key = f"tasks.audio.decode:{caching.hashlib.sha256(source).hexdigest()}"
    assert "tasks.core.caching" in stored[key]

    # A fresh process reads the memo instead of parsing: a planted answer is believed...
    stored[key] = [*stored[key], "gensim"]
    memo.write_text(json.dumps(stored))
    monkeypatch.setattr(caching, "_IMPORTS", {})
    monkeypatch.setattr(caching, "_IMPORTS_STATE", {"loaded": False, "dirty": False})
    monkeypatch.setattr(caching, "_parse_imports", lambda *a: pytest.fail("parsed again"))
    caching._import_closure.cache_clear()
    assert "gensim" in caching._import_closure("tasks.audio.decode").third_party
    # ...and an edited source is another digest: parsed, not taken from the memo.
    monkeypatch.undo()
    monkeypatch.setenv("GESTUREBOT_CACHE", str(tmp_path))
    original = caching.read_source
    monkeypatch.setattr(caching, "read_source", lambda path: original(path) + (
        b"\n# edited\n" if path.name == "decode.py" else b""))
    caching._import_closure.cache_clear()
    assert caching._import_closure("tasks.audio.decode") == expected
    caching._import_closure.cache_clear()


def test_canonical_hashes_dataclasses_by_field_and_rejects_opaque_objects() -> None:
    assert caching.canonical(ToyConfig(2.0)) == {
        "__type__": f"{ToyConfig.__module__}.ToyConfig", "scale": 2.0}
    assert caching.canonical({"b": (1, Path("/x")), "a": None}) == {"a": None, "b": [1, "/x"]}
    with pytest.raises(ConfigError, match="cannot hash a task input of type object"):
        caching.canonical(object())


def test_a_word_model_from_a_moved_data_root_has_the_same_key() -> None:
    """An upstream result recorded in the original data root names its folder there; the
    samples stage's key in a copy must not see that absolute path (its id names the model)."""
    import dataclasses

    from tasks.learning.word_vectors import WordModel, WordVectorConfig

    here = WordModel(model_id="w2v-abc", show="tiny", path="/old/root/models/w2v-abc",
                     corpus_fingerprint="c", vocab_size=1, lookup_size=1, n_sentences=1,
                     n_tokens=1, train_videos=("v",), n_pretrained_overlap=0,
                     config=WordVectorConfig())
    moved = dataclasses.replace(here, path="/new/root/models/w2v-abc")
    assert caching.canonical(here) == caching.canonical(moved)
    assert "path" not in caching.canonical(here)
    assert caching.canonical(here) != caching.canonical(dataclasses.replace(here, model_id="x"))


def test_an_upstream_write_enters_by_content_not_by_table_version() -> None:
    one = io.WriteResult("clips", (("show", "s"),), 3, version=4, fingerprint="f")
    other = io.WriteResult("clips", (("show", "s"),), 3, version=9, fingerprint="f",
                           committed=False)
    assert caching.canonical(one) == caching.canonical(other)


def test_file_hash_names_a_missing_input(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="does not exist"):
        caching.file_sha256(tmp_path / "gone.mp4")


def test_tables_need_the_settings_parameter() -> None:
    policy = caching.stage_cache_policy(tables={"clips": ("show",)})
    with pytest.raises(ConfigError, match="needs the task's Settings"):
        policy.key_payload("tasks.audio.decode", {"show": "synth"})


def test_no_stage_keeps_a_code_version_of_its_own() -> None:
    root = caching.PROJECT_ROOT
    for package in ("tasks", "flows", "storage_schemas", "models"):
        for path in (root / package).rglob("*.py"):
            text = path.read_text()
            for scheme in ("CODE_VERSION", "_code_version", "GENERATOR_VERSION", "CodeVersion",
                           "CODE_MODULES"):
                assert scheme not in text, f"{path}: {scheme} (use caching.code_version)"


def test_the_batched_output_check_agrees_with_one_fingerprint_per_partition(
        settings: Settings) -> None:
    for video in ("a", "b", "c"):
        rows = [{**r, "video_id": video, "clip_id": f"{video}-{r['clip_id']}"}
                for r in valid_rows("clips", 2)]
        io.write_partition("clips", rows, settings, show="synth", video_id=video)
    asked = [{"show": "synth", "video_id": v} for v in ("c", "a", "gone", "b")]
    assert io.fingerprints("clips", settings, asked) == [
        io.fingerprint("clips", settings, **p) for p in asked]
    assert io.fingerprints("clips", settings, asked)[2] == io.empty_fingerprint("clips")
