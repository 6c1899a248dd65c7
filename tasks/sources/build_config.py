"""One build config per show: every stage setting, from the manifest, with `--set` overrides.

A show manifest's stage sections (`[download]`, `[segmentation]`, `[asr]`, `[pose]` with
`[pose.estimator]` / `[pose.tracking]` / `[pose.filters]`, `[normalize]`, `[split]`,
`[word_vectors]`, `[samples]`, `[train]` with `[train.model]`) are the fields of each stage's
own config dataclass, read strictly (tasks/core/config_fields.py): unknown keys, wrong types and
each config's own rules are errors naming the file, the section and the field. What a manifest
leaves out keeps the stage's default. `gesturebot build --print-config` shows the result and
`--set pose.workers=1` overrides one value for a run.

The split of videos into train/val/test (paper V: no video in two splits) is one setting,
`[split]`, used by the normalisation statistics, the word vectors and the samples alike.
"""

from __future__ import annotations

import copy
import dataclasses
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from storage_schemas.core.errors import ConfigError
from storage_schemas.core.vocab import SPEAKING
from tasks.audio.asr import AsrConfig
from tasks.audio.speakers import SegmentationConfig
from tasks.core.config_fields import as_table, from_table, sub_table, toml_value
from tasks.core.splits import SplitConfig
from tasks.gesture.normalize import NormalizeConfig
from tasks.learning.samples import SampleConfig
from tasks.learning.train_config import TrainConfig, model_config
from tasks.learning.word_vectors import WordVectorConfig
from tasks.pose.stage import PoseStageConfig
from tasks.sources.ytdlp import DownloadConfig

# The training settings the README recommends (its "Training" numbers: on the Synth Show, lr
# 0.001 beat the paper's 0.01 for both models, listening 0.559 vs 0.592 and speaking 1.845 vs
# 2.143 test L). Every build and retrain uses them unless a manifest's [train] says otherwise.
RECOMMENDED_LEARNING_RATE = 0.001
# The speaking model also reads whose motion it makes (`Seq2SeqConfig.role_input`): on the
# demo's data its test L was 1.5436 / 1.5517 (two seeds) against the paper model's 1.6744 /
# 1.6853 (mean pose 1.8031; the README's "Model variants" table). Listening keeps the paper's
# model; the paper's speaking model is the benchmark's reproduction row
# (`[train.speaking.model] role_input = false` in a manifest trains it).
RECOMMENDED_TRAIN = TrainConfig(learning_rate=RECOMMENDED_LEARNING_RATE).with_kind(
    SPEAKING, model=model_config(role_input=True))

# Paths in these fields are relative to the manifest, like every path in a manifest.
PATH_FIELDS = (("asr", "model_dir"), ("word_vectors", "pretrained_path"),
               ("pose", "estimator", "model_path"))
# The split is set once, in [split]: these configs take it from there.
SPLIT_USERS = ("word_vectors", "samples")


@dataclass(frozen=True)
class BuildConfig:
    """Every stage setting of one show's build and training (a manifest's stage sections).

    `split` is the one train/val/test split: `word_vectors.split` and `samples.split` are set
    from it.
    """

    download: DownloadConfig = field(default_factory=DownloadConfig)
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    asr: AsrConfig = field(default_factory=AsrConfig)
    pose: PoseStageConfig = field(default_factory=PoseStageConfig)
    normalize: NormalizeConfig = field(default_factory=NormalizeConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    word_vectors: WordVectorConfig = field(default_factory=WordVectorConfig)
    samples: SampleConfig = field(default_factory=SampleConfig)
    train: TrainConfig = RECOMMENDED_TRAIN

    def __post_init__(self) -> None:
        for name in SPLIT_USERS:
            config = getattr(self, name)
            if config.split != self.split:
                object.__setattr__(self, name, dataclasses.replace(config, split=self.split))

    @classmethod
    def from_tables(cls, data: Mapping[str, Any], where: str, base_dir: Path | None = None,
                    base: BuildConfig | None = None) -> BuildConfig:
        """The config of a manifest's stage sections (`data` may hold other tables too)."""
        sections = {name: value for name, value in data.items() if name in SECTIONS}
        for name, value in sections.items():
            if not isinstance(value, Mapping):
                raise ConfigError(f"{where}: `{name}` must be a table ([{name}]), not "
                                  f"{type(value).__name__}")
            if name in SPLIT_USERS and "split" in value:
                raise ConfigError(f"{sub_table(where, name)} split: the split is set once for "
                                  "the whole build, in [split] (train, val, test, salt)")
        if base_dir is not None:
            sections = _resolve_paths(sections, base_dir)
        return from_table(cls, sections, where, base=base or cls())

    def with_overrides(self, assignments: Sequence[str]) -> BuildConfig:
        """This config with `--set section.field=value` assignments applied (TOML values; a
        bare word is a string)."""
        if not assignments:
            return self
        # `--set train.max_epochs=50` is for every kind, also one with its own settings
        # ([train.speaking]); `--set train.speaking.max_epochs=50` for that kind only
        # (tasks/core/config_fields.py).
        return BuildConfig.from_tables(parse_assignments(assignments), "--set", base=self)

    def to_toml(self) -> str:
        """Every setting as manifest sections (unset optional values as comments)."""
        lines: list[str] = []
        for name in SECTIONS:
            table = as_table(getattr(self, name))
            if name in SPLIT_USERS:
                table.pop("split", None)
            for key in SET_ELSEWHERE.get(name, ()):
                table.pop(key, None)
            _write_table(lines, name, table)
        return "\n".join(lines).strip() + "\n"


SECTIONS = tuple(f.name for f in dataclasses.fields(BuildConfig))
# Fields of a section's config that the manifest sets in another table (never written in the
# section itself): the number of guests is a fact of the show, `[show] guests`.
SET_ELSEWHERE: dict[str, tuple[str, ...]] = {"segmentation": ("guests",)}


def parse_assignments(assignments: Sequence[str]) -> dict[str, Any]:
    """`["pose.workers=1", "train.learning_rate=0.001"]` as nested tables."""
    tables: dict[str, Any] = {}
    for assignment in assignments:
        key, sep, raw = assignment.partition("=")
        path = [part.strip() for part in key.split(".")]
        if not sep or len(path) < 2 or not all(path):
            raise ConfigError(f"--set {assignment!r}: write section.field=value, e.g. "
                              "--set pose.workers=1 (sections: " + ", ".join(SECTIONS) + ")")
        if path[0] not in SECTIONS:
            raise ConfigError(f"--set {assignment!r}: unknown section {path[0]!r}; sections: "
                              + ", ".join(SECTIONS))
        try:
            value = tomllib.loads(f"value = {raw.strip()}")["value"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()  # a bare word: a string (--set asr.backend=faster-whisper)
        target = tables
        for part in path[:-1]:
            target = target.setdefault(part, {})
            if not isinstance(target, dict):
                raise ConfigError(f"--set {assignment!r}: {part} is a value, not a section")
        target[path[-1]] = value
    return tables


def _resolve_paths(sections: dict[str, Any], base_dir: Path) -> dict[str, Any]:
    resolved = copy.deepcopy(sections)
    for path in PATH_FIELDS:
        table: Any = resolved
        for part in path[:-1]:
            table = table.get(part) if isinstance(table, dict) else None
            if table is None:
                break
        if isinstance(table, dict):
            value = table.get(path[-1])
            if isinstance(value, str) and value and not Path(value).is_absolute():
                table[path[-1]] = str((base_dir / value).resolve())
    return resolved


def _write_table(lines: list[str], name: str, table: Mapping[str, Any]) -> None:
    lines.append(f"[{name}]")
    nested = {k: v for k, v in table.items() if isinstance(v, Mapping)}
    for key, value in table.items():
        if key in nested:
            continue
        lines.append(f"# {key} = (unset)" if value is None else f"{key} = {toml_value(value)}")
    lines.append("")
    for key, value in nested.items():
        _write_table(lines, f"{name}.{key}", value)


# --------------------------------------------------------------------------------------------
# The field-by-field reference in docs/manifest.md, generated from the config dataclasses (a
# test keeps the committed file equal to this output).

DOC_BEGIN = "<!-- begin generated reference: python -m tasks.sources.build_config --write-docs -->"
DOC_END = "<!-- end generated reference -->"
DOC_PATH = Path(__file__).resolve().parents[2] / "docs" / "manifest.md"


def _field_notes(cls: type) -> dict[str, str]:
    """Each field's comment in the class source: on its line, or the comment lines above it."""
    import inspect
    import re

    notes: dict[str, str] = {}
    above: list[str] = []
    for line in inspect.getsource(cls).splitlines():
        stripped = line.strip()
        if stripped.startswith("#"):
            above.append(stripped.lstrip("# ").strip())
            continue
        match = re.match(r"\s{4}([a-z_][a-z0-9_]*)\s*:", line)
        if match:
            name = match.group(1)
            trailing = line.split("  # ", 1)[1].strip() if "  # " in line else ""
            notes[name] = " ".join([*above, trailing]).strip()
        above = []
    return notes


def _reference_rows(section: str, cls: type, default: Any, lines: list[str],
                    inside: type | None = None) -> None:
    from tasks.core.config_fields import _optional, _type_name, settable_fields

    notes = _field_notes(cls)
    nested = []
    lines += [f"### `[{section}]`: `{cls.__name__}` (`{cls.__module__}`)", ""]
    doc = (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""
    if doc:
        lines += [doc, ""]
    lines += ["| field | type | default | meaning |", "| --- | --- | --- | --- |"]
    for name, kind in settable_fields(cls).items():
        if section in SPLIT_USERS and name == "split":
            continue
        if name in SET_ELSEWHERE.get(section, ()):
            continue
        if inside is cls and _optional(kind)[0] is cls:
            continue  # `[train.speaking]` holds no per-kind tables of its own
        value = getattr(default, name)
        if dataclasses.is_dataclass(value):
            nested.append((f"{section}.{name}", type(value), value))
            lines.append(f"| `{name}` | table | `[{section}.{name}]` | see below |")
            continue
        shown = "unset" if value is None else f"`{toml_value(value)}`"
        meaning = notes.get(name, "").replace("|", "\\|")
        lines.append(f"| `{name}` | {_type_name(kind)} | {shown} | {meaning} |")
    lines.append("")
    for name, kind, value in nested:
        _reference_rows(name, kind, value, lines, inside=cls)


def reference_markdown() -> str:
    """Every manifest stage section, field by field: type, default and meaning."""
    default = BuildConfig()
    lines = [DOC_BEGIN, ""]
    for section in SECTIONS:
        value = getattr(default, section)
        _reference_rows(section, type(value), value, lines)
    lines.append(DOC_END)
    return "\n".join(lines) + "\n"


def documented(text: str) -> str:
    """`text` (docs/manifest.md) with its generated reference replaced by the current one."""
    head, begin, rest = text.partition(DOC_BEGIN)
    if not begin:
        return text.rstrip() + "\n\n" + reference_markdown()
    _, end, tail = rest.partition(DOC_END + "\n")
    return head + reference_markdown() + (tail if end else "")


if __name__ == "__main__":
    import sys

    if sys.argv[1:] == ["--write-docs"]:
        DOC_PATH.write_text(documented(DOC_PATH.read_text() if DOC_PATH.exists() else ""))
        print(f"wrote {DOC_PATH}")
    else:
        print(BuildConfig().to_toml(), end="")
