"""build-dataset through the real pipeline on a tiny Synth Show (Prefect test harness):
tables written, a rerun all cache hits, a new video computes only its own branch (on a Dask
LocalCluster of 2 workers), and a changed setting recomputes only what depends on it.

The tests share one data root and run in order (each builds on the previous one's caches).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from flows.build_dataset import BuildSummary, build_dataset
from flows.runtime import RunnerConfig, run_flow
from storage_schemas import TABLES, io
from storage_schemas.core.errors import ConfigError
from storage_schemas.core.settings import Settings
from tasks.sources.plan import synth_config
from tests.flows.conftest import tiny_manifest

pytestmark = pytest.mark.slow

PER_VIDEO = ("decode_audio", "segment_speakers", "transcribe", "estimate_poses")
SHOW_LEVEL = ("normalize_poses", "train_word_vectors", "build_samples")




@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("build")


@pytest.fixture(scope="module")
def shared(root: Path) -> Settings:
    return Settings(data_root=str(root / "data"))


def build(settings: Settings, manifest: Path, runner: RunnerConfig | None = None,
          overrides: list[str] | None = None) -> BuildSummary:
    params = {"overrides": overrides} if overrides else {}
    state = run_flow(build_dataset, settings, runner, manifest=str(manifest), **params)
    assert state.is_completed(), state.message
    return state.result()


def states(summary: BuildSummary) -> dict[tuple[str, str], str]:
    return {(o.stage, o.item): o.state for o in summary.outcomes}


def test_synth_options_map_to_the_generator_config() -> None:
    config = synth_config("tiny", {"episodes": 3, "seed": 5})
    assert (config.show, config.n_episodes, config.seed) == ("tiny", 3, 5)
    with pytest.raises(ConfigError, match="unknown synth options"):
        synth_config("tiny", {"episodez": 3})


def test_build_writes_every_table_and_a_rerun_is_all_cache_hits(
        prefect_harness, shared: Settings, root: Path) -> None:
    manifest = tiny_manifest(root / "tiny.toml", episodes=1)
    first = build(shared, manifest)
    assert first.failed == []
    for name in TABLES:
        assert first.table_rows[name] > 0, (name, first.table_rows)
    video = "tiny-7-e000"
    assert io.read("videos", shared, show="tiny").get_column("video_id").to_list() == [video]

    again = build(shared, manifest)
    cached = states(again)
    for stage in PER_VIDEO:
        assert cached[(stage, video)] == "Cached", (stage, cached)
    for stage in SHOW_LEVEL:
        assert cached[(stage, "tiny")] == "Cached", (stage, cached)
    assert again.table_rows == first.table_rows


def test_a_new_video_on_a_dask_cluster_computes_only_its_branch(
        prefect_harness, shared: Settings, root: Path) -> None:
    manifest = tiny_manifest(root / "tiny2.toml", episodes=2)
    summary = build(shared, manifest, RunnerConfig(kind="dask", workers=2))
    seen = states(summary)
    assert summary.failed == []
    for stage in PER_VIDEO:
        assert seen[(stage, "tiny-7-e000")] == "Cached", (stage, seen)
        assert seen[(stage, "tiny-7-e001")] == "Completed", (stage, seen)
    for stage in SHOW_LEVEL:  # new partitions: the show-level stages recompute
        assert seen[(stage, "tiny")] == "Completed", (stage, seen)
    videos = io.read("poses", shared, show="tiny").get_column("video_id").unique().sort()
    assert videos.to_list() == ["tiny-7-e000", "tiny-7-e001"]


def test_a_changed_setting_recomputes_only_what_depends_on_it(
        prefect_harness, shared: Settings, root: Path) -> None:
    manifest = root / "tiny2.toml"
    # As `gesturebot build --set samples.stride_frames=35` passes it.
    summary = build(shared, manifest, overrides=["samples.stride_frames=35"])
    seen = states(summary)
    assert {s for (stage, _), s in seen.items() if stage in (*PER_VIDEO, "normalize_poses",
                                                             "train_word_vectors")} == {"Cached"}
    assert seen[("build_samples", "tiny")] == "Completed"


def test_the_dataset_report_renders_in_a_headless_browser(
        prefect_harness, shared: Settings) -> None:
    """Every build writes the report; with an avatar video in the data root it shows it too.

    Opened in real headless Chromium: no console or page error, no failed request, every
    image decoded, the avatar video loaded and playing.
    """
    import polars as pl

    from storage_schemas import layout, views
    from tasks.motion import scenes
    from tasks.motion import synthesize as synthesis
    from tasks.report.dataset import report_dir, write_dataset_report
    from tests.browser import check_page

    index = report_dir(shared, "tiny") / "index.html"
    assert index.is_file(), "build-dataset wrote no report"
    clip = views.clip_status(shared).filter(pl.col("usable")).collect()["clip_id"][0]
    scene = scenes.build_scene(shared, clip=clip, model="none", method="vector")
    synthesis.synthesize(scene, shared.local_path(layout.SYNTHESIS_DIR, "report-test"),
                         synthesis.SynthesisConfig())
    result = write_dataset_report("tiny", shared)
    assert result.has_avatar and result.videos == 2

    page = check_page(Path(result.path).as_uri())
    assert page["status"] in (0, 200, None)
    assert page["consoleErrors"] == [] and page["pageErrors"] == [] and page["failed"] == []
    assert len(page["images"]) >= 4, page["images"]  # per video: quality figure + thumbnails
    assert all(i["complete"] and i["width"] > 0 for i in page["images"]), page["images"]
    assert any(i["src"].startswith("thumb-") for i in page["images"])
    assert page["svgs"] == 2  # one speaker timeline per video
    [video] = page["videos"]
    assert video["readyState"] >= 2 and video["width"] > 0 and video["error"] is None, video
    assert video["duration"] > 1.0 and video["played"] is True, video


def _readme_queries() -> list[list[str]]:
    """Every `gesturebot query ...` line of the README, as argv (a trailing `| cmd` dropped)."""
    import shlex

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    lines = [line.strip() for line in readme.splitlines()]
    found = []
    for line in lines:
        words = shlex.split(line, comments=True) if "gesturebot query" in line else []
        if words and words[0].endswith("gesturebot") and words[1] == "query":
            found.append(words[1:words.index("|")] if "|" in words else words[1:])
    return found


def test_every_readme_query_returns_rows_on_a_built_show(
        prefect_harness, shared: Settings, root: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import json

    import polars as pl
    from typer.testing import CliRunner

    from flows.cli import app

    queries = _readme_queries()
    assert len(queries) >= 6, queries
    monkeypatch.setenv("GESTUREBOT_DATA", shared.data_root)
    runner = CliRunner()
    for argv in queries:
        if "--output" in argv:  # a file: written into the test's folder, then read back
            out = root / "readme-query.parquet"
            at = argv.index("--output") + 1
            argv = [*argv[:at], str(out), *argv[at + 1:]]
            result = runner.invoke(app, argv)
            assert result.exit_code == 0, (argv, result.output)
            assert pl.read_parquet(out).height > 0, argv
            continue
        plain = [a for i, a in enumerate(argv) if a not in ("--format", "-f")
                 and (i == 0 or argv[i - 1] not in ("--format", "-f"))]
        result = runner.invoke(app, [*plain, "--format", "json"])
        assert result.exit_code == 0, (argv, result.output)
        assert json.loads(result.stdout), f"no rows: {' '.join(argv)}"
