"""Flow `build-dataset`: one show -> every table, as in DESIGN.md's pipeline diagram.

Per-video stages are mapped, so a video that fails fails only its own branch (recorded in the
summary artifact; the other videos go on). The show-level stages (normalisation statistics,
word vectors, samples) run over every partition of the show that exists when they start,
including branches that completed in earlier runs and ground-truth episodes written by the
Synth Show's fast mode. Every task is cached on its inputs' content, config and code
(tasks/caching.py): a rerun of an unchanged build is all cache hits.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from prefect import allow_failure, flow
from prefect.futures import PrefectFuture

from flows.reporting import Outcome, failed, outcomes, publish_summary
from flows.runtime import default_task_runner, resolve_settings
from tasks.build_samples import SampleConfig, build_samples_task
from tasks.embed_words import WordVectorConfig, train_word_vectors_task
from tasks.errors import GesturebotError
from tasks.normalize import NormalizeConfig, normalize_poses
from tasks.settings import Settings


@dataclass(frozen=True)
class ShowConfigs:
    """Configs of the show-level stages (each stage validates its own)."""

    normalize: NormalizeConfig = NormalizeConfig()
    word_vectors: WordVectorConfig = WordVectorConfig()
    samples: SampleConfig = SampleConfig()


@dataclass(frozen=True)
class BuildSummary:
    """What a build did: every branch's outcome and the rows per table afterwards."""

    show: str
    outcomes: tuple[Outcome, ...]
    table_rows: dict[str, int]

    @property
    def failed(self) -> list[Outcome]:
        return failed(self.outcomes)


class BuildFailed(GesturebotError):
    """Some branches of a build failed; the rest completed and were written."""


def build_show_tables(show: str, settings: Settings, configs: ShowConfigs,
                      after: Sequence[PrefectFuture] = ()) -> list[Outcome]:
    """normalize_poses -> train_word_vectors -> build_samples for one show.

    `after`: the per-video branches to wait for; a failed branch does not block the show-level
    stages (allow_failure), they use whatever partitions were written.
    """
    upstream = [allow_failure(f) for f in after]
    normalized = normalize_poses.submit(show, settings, configs.normalize, wait_for=upstream)
    vectors = train_word_vectors_task.submit(settings, show, configs.word_vectors,
                                             wait_for=upstream)
    samples = build_samples_task.submit(settings, show, vectors, configs.samples,
                                        wait_for=[normalized])
    return [*outcomes("normalize_poses", [show], [normalized]),
            *outcomes("train_word_vectors", [show], [vectors]),
            *outcomes("build_samples", [show], [samples])]


@flow(name="build-dataset", task_runner=default_task_runner())
def build_dataset(show: str, data_root: str | None = None,
                  configs: ShowConfigs = ShowConfigs(),
                  fail_on_branch_error: bool = True) -> BuildSummary:
    """Build every table of one show; the summary artifact lists each branch's outcome."""
    settings = resolve_settings(data_root)
    records = build_show_tables(show, settings, configs)
    counts = publish_summary("build-dataset", records, settings)
    summary = BuildSummary(show, tuple(records), counts)
    if fail_on_branch_error and summary.failed:
        raise BuildFailed(
            f"build-dataset {show}: {len(summary.failed)} branch(es) failed "
            f"({', '.join(f'{r.stage}[{r.item}]' for r in summary.failed)}); the others were "
            "written. See the summary artifact, fix the input, and rerun: completed work is "
            "cached")
    return summary
