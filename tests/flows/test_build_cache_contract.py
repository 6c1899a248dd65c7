"""The cache contract through the real build-dataset flow (real Prefect, Delta tables, pose model)
on a tiny two-episode Synth Show: lost outputs are rebuilt, a code edit reruns exactly the
stages importing it, a code change that yields the same rows leaves every table identical,
and a copied data root is all cache hits.

The tests share one data root and run in order (each starts from the previous one's state).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import polars as pl
import pytest
from polars.testing import assert_frame_equal

from flows.build_dataset import BuildSummary, build_dataset
from flows.runtime import run_flow
from storage_schemas import TABLES, io
from storage_schemas.core.settings import Settings
from tasks.core import caching
from tests.flows.conftest import tiny_manifest

pytestmark = pytest.mark.slow

VIDEOS = ("tiny-7-e000", "tiny-7-e001")
PER_VIDEO = ("decode_audio", "segment_speakers", "transcribe", "estimate_poses")
SHOW_LEVEL = ("normalize_poses", "train_word_vectors", "build_samples")
PER_VIDEO_TABLES = ("videos", "clips", "words", "clip_poses", "poses")
# Columns written at build time (not content): left out when comparing tables.
WALL_CLOCK = {"created_at", "ingested_at"}


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("contract")


@pytest.fixture(scope="module")
def shared(root: Path) -> Settings:
    return Settings(data_root=str(root / "data"))


@pytest.fixture(scope="module")
def manifest(root: Path) -> Path:
    return tiny_manifest(root / "tiny.toml", episodes=2)


def build(settings: Settings, manifest: Path) -> dict[tuple[str, str], str]:
    state = run_flow(build_dataset, settings, manifest=str(manifest))
    assert state.is_completed(), state.message
    summary: BuildSummary = state.result()
    assert summary.failed == []
    return {(o.stage, o.item): o.state for o in summary.outcomes}


def snapshot(settings: Settings, leave_out: frozenset[str] = frozenset()
             ) -> dict[str, pl.DataFrame]:
    """Every table's rows in a canonical order, wall-clock columns (and `leave_out`) left out."""
    out = {}
    for name, spec in TABLES.items():
        frame = io.read(name, settings)
        frame = frame.drop([c for c in frame.columns if c in WALL_CLOCK | leave_out])
        key = [c for c in dict.fromkeys((*spec.partition_by, *spec.primary_key))
               if c in frame.columns]
        out[name] = frame.sort(key) if key else frame
    return out


def assert_same_tables(before: dict[str, pl.DataFrame], after: dict[str, pl.DataFrame],
                       tables: tuple[str, ...] | None = None) -> None:
    """Same rows; floats within 1e-5 relative (a re-estimated video's keypoints may differ in
    their last bits: the pose model's threaded kernels need not sum in the same order)."""
    for name in tables or tuple(before):
        assert after[name].height == before[name].height, (
            f"table {name}: {after[name].height} rows after the rebuild, "
            f"{before[name].height} before")
        try:
            assert_frame_equal(after[name], before[name], check_exact=False, rel_tol=1e-5,
                               abs_tol=1e-6)
        except AssertionError as exc:
            raise AssertionError(f"table {name} differs after the rebuild: {exc}") from None


def edit_module(monkeypatch: pytest.MonkeyPatch, module: str, extra: bytes) -> None:
    """Make the code hash see `module`'s source with `extra` appended (an edit on disk)."""
    path = caching._module_file(module)
    assert path is not None, f"{module} is not a module of the project any more: update the test"
    original = caching.read_source

    def edited(source: Path) -> bytes:
        return original(source) + (extra if source == path else b"")

    monkeypatch.setattr(caching, "read_source", edited)


def ran(seen: dict[tuple[str, str], str]) -> set[tuple[str, str]]:
    return {k for k, state in seen.items() if state != "Cached" and k[0] != "download"}


@pytest.fixture(scope="module")
def built(prefect_harness, shared: Settings, manifest: Path) -> dict[str, pl.DataFrame]:
    build(shared, manifest)
    tables = snapshot(shared)
    for name in TABLES:
        assert tables[name].height > 0, name
    return tables


def test_a_deleted_output_partition_is_rebuilt(built, shared: Settings, manifest: Path) -> None:
    io.delete_partition("words", shared, show="tiny", video_id=VIDEOS[0])
    io.delete_partition("poses", shared, show="tiny", video_id=VIDEOS[1])
    seen = build(shared, manifest)
    assert ("transcribe", VIDEOS[0]) in ran(seen)
    assert ("estimate_poses", VIDEOS[1]) in ran(seen)
    assert seen[("transcribe", VIDEOS[1])] == "Cached"
    assert seen[("estimate_poses", VIDEOS[0])] == "Cached"
    assert seen[("segment_speakers", VIDEOS[0])] == "Cached"
    assert_same_tables(built, snapshot(shared))


def test_deleting_all_tables_rebuilds_every_one(built, shared: Settings,
                                                manifest: Path) -> None:
    shutil.rmtree(Path(shared.data_root) / "tables")
    seen = build(shared, manifest)
    for video in VIDEOS:
        for stage in ("segment_speakers", "transcribe", "estimate_poses"):
            assert seen[(stage, video)] != "Cached", (stage, video, seen)
    assert_same_tables(built, snapshot(shared))


def test_editing_a_module_reruns_exactly_the_stages_that_import_it(
        built, shared: Settings, manifest: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    edit_module(monkeypatch, "tasks.core.splits", b"\n# edited\n")
    seen = build(shared, manifest)
    # splits decides train/val/test: the statistics, the word vectors and the samples
    assert ran(seen) == {(stage, "tiny") for stage in SHOW_LEVEL}
    # The per-video tables are untouched. (The statistics and word model ids name their code,
    # so the show-level tables now carry new ids; undoing the edit brings the old ones back.)
    assert_same_tables(built, snapshot(shared), PER_VIDEO_TABLES)


def test_a_code_change_with_the_same_output_leaves_the_tables_identical(
        built, shared: Settings, manifest: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # The speaker segmentation's algorithm (the "innocent change" to the speaker stage)
    edit_module(monkeypatch, "tasks.audio.speakers.segment", b"\n# a docstring edit\n")
    versions = {name: io.table_version(name, shared) for name in ("clips", "words", "poses")}
    seen = build(shared, manifest)
    assert {("segment_speakers", v) for v in VIDEOS} <= ran(seen)
    # the same clips: nothing committed, so what reads them is still cached
    for video in VIDEOS:
        assert seen[("estimate_poses", video)] == "Cached"
    assert {name: io.table_version(name, shared) for name in versions} == versions
    assert_same_tables(built, snapshot(shared))


def test_a_copied_data_root_is_all_cache_hits(built, shared: Settings, manifest: Path,
                                              root: Path) -> None:
    copy = Settings(data_root=str(root / "moved" / "data"))
    shutil.copytree(shared.data_root, copy.data_root)
    away = Path(shared.data_root).with_name("away")
    Path(shared.data_root).rename(away)  # moved, not only copied: nothing may point back
    try:
        seen = build(copy, manifest)
        assert ran(seen) == set(), seen
        assert_same_tables(built, snapshot(copy))
        stored = io.read("videos", copy, show="tiny").get_column("media_path").to_list()
        assert all(not Path(p).is_absolute() for p in stored), stored
    finally:
        away.rename(shared.data_root)


def test_a_video_withdrawn_from_the_manifest_leaves_every_table(
        built, shared: Settings, root: Path) -> None:
    assert VIDEOS[1] in set(io.read("clips", shared, show="tiny").get_column("video_id"))
    fewer = tiny_manifest(root / "tiny-one.toml", episodes=1)  # episode e001 taken out
    seen = build(shared, fewer)
    assert (("decode_audio", VIDEOS[1])) not in seen
    for name in ("segmentations", "clips", "words", "clip_poses", "video_poses", "poses",
                 "poses_normalized", "samples"):
        left = set(io.read(name, shared, show="tiny").get_column("video_id"))
        assert left == {VIDEOS[0]}, (name, left)
    assert seen[("build_samples", "tiny")] == "Completed"
