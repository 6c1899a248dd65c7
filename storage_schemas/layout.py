"""The data-root layout: every path template lives here and nowhere else.

```
<data root>/
  tables/<table>/_delta_log/...                                 (a Delta table's commits)
  tables/<table>/show=<show>/video_id=<video_id>/part-*.parquet (its data files, hive folders)
  media/<show>/<video_id>/...                                   (downloads, decoded audio)
  synth/<show>/<episode>/...                                    (generated Synth Show)
  models/...                                                    (word vectors, pose bundle)
  models/word2vec/<word model>/, models/fgd/<key>/              (word vectors, FGD encoders)
  checkpoints/<run>/...                                         (training checkpoints)
  synthesis/<name>/                                             (`gesturebot synthesize` outputs)
  reports/<show>/index.html                                     (the dataset report)
  locks/                                                        (one build per show)
  prefect-results/                                              (persisted task results)
  mlflow.db, mlruns/                                            (embedded MLflow)
```
"""

from __future__ import annotations

import re
from pathlib import Path, PurePosixPath

from storage_schemas import files
from storage_schemas.core import vocab
from storage_schemas.core.errors import InvalidIdError
from storage_schemas.core.settings import Settings

TABLES_DIR = "tables"
MEDIA_DIR = "media"
SYNTH_DIR = "synth"
# an episode's ground truth in SYNTH_DIR/<show>/<video_id>/: turns, words, gesture events
SYNTH_TRUTH_FILE = "truth.json"
MODELS_DIR = "models"
CHECKPOINTS_DIR = "checkpoints"
PREFECT_RESULTS_DIR = "prefect-results"
WORD_VECTORS_DIR = "word2vec"  # under MODELS_DIR, and the MLflow artifact folder of a word model
SYNTHESIS_DIR = "synthesis"  # `gesturebot synthesize` outputs, one folder per name
FGD_DIR = "fgd"  # under MODELS_DIR: the FGD feature encoders, one folder per training split key
EVENTS_DIR = "events"  # under MODELS_DIR: the gesture-event detectors, one per training split key
REPORTS_DIR = "reports"  # the dataset report, one folder per show
LOCKS_DIR = "locks"  # one build per show: the build-slot lock files
TEMP_PREFIX = ".tmp-"

# Safe path component: letters, digits, '.', '_', '-', not starting with '.' ('..', hidden
# files) and at most 128 characters. YouTube ids ([A-Za-z0-9_-]{11}) fit.
_ID_RE = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,127}")


ID_MAX = 128
RUN_KEY_CHARS = 12  # hex digits of a training's run key (tasks.learning.train.run_key)
# The longest id made from a show name is a training's checkpoint folder,
# `<show>-<kind>-<method>-<learning target>-<run key>`: a show name may take what is left.
SHOW_NAME_MAX = ID_MAX - RUN_KEY_CHARS - 4 - max(map(len, vocab.KINDS)) \
    - max(map(len, vocab.METHODS)) - max(map(len, vocab.LEARNING_TARGETS))


def validate_show_name(value: object, what: str = "show name") -> str:
    """A show name: a safe id of at most SHOW_NAME_MAX characters (so every id built on it fits)."""
    text = validate_id(value, what, max_chars=SHOW_NAME_MAX)
    if len(text) > SHOW_NAME_MAX:
        raise InvalidIdError(
            f"{what} {text!r} is {len(text)} characters long: at most {SHOW_NAME_MAX} (ids "
            f"built from it, such as training checkpoints, must stay within {ID_MAX})")
    return text


def validate_id(value: object, what: str = "id", max_chars: int = ID_MAX) -> str:
    """Return `value` if it is safe as one path component, else raise InvalidIdError.

    `max_chars`: the length the message quotes (a show name's limit is SHOW_NAME_MAX)."""
    text = str(value)
    if not _ID_RE.fullmatch(text) or text in {".", ".."}:
        raise InvalidIdError(
            f"{what} {text!r} cannot be used as a path component: use letters, digits, '.', '_' "
            f"and '-' only (no '/', '..', spaces or control characters), at most {max_chars} "
            "characters"
        )
    return text


def table_path(root: str, table: str) -> str:
    return f"{root}/{TABLES_DIR}/{validate_id(table, 'table name')}"


def table_uri(settings: Settings, table: str) -> str:
    """The table folder as a URI/path polars can scan."""
    if settings.local_root is not None:
        return table_path(settings.local_root, table)
    return table_path(settings.data_root.rstrip("/"), table)


def media_dir(settings: Settings, show: str, video_id: str) -> str:
    return str(
        settings.local_path(MEDIA_DIR, validate_id(show, "show"), validate_id(video_id, "video_id"))
    )


def synth_dir(settings: Settings, show: str) -> str:
    return str(settings.local_path(SYNTH_DIR, validate_id(show, "show")))


def models_dir(settings: Settings, *parts: str) -> str:
    return str(settings.local_path(MODELS_DIR, *(validate_id(p, "model path") for p in parts)))


def synthesis_dir(settings: Settings, name: str) -> Path:
    """The folder of one `gesturebot synthesize` output (`name` must be a safe id)."""
    return settings.local_path(SYNTHESIS_DIR, validate_id(name, "synthesis name"))


def checkpoints_dir(settings: Settings, run: str) -> str:
    return str(settings.local_path(CHECKPOINTS_DIR, validate_id(run, "run")))


def prefect_results_dir(settings: Settings) -> str:
    """Persisted task results: a folder, or a URI on an object-store root (shared by workers)."""
    if settings.local_root is None:
        return f"{settings.data_root.rstrip('/')}/{PREFECT_RESULTS_DIR}"
    return str(settings.local_path(PREFECT_RESULTS_DIR))


# Paths stored in tables are relative to the data root (a data root copied or moved elsewhere
# keeps working and stays cached); a file outside the data root keeps its absolute path.


def relative_to_root(settings: Settings, path: str | Path | None) -> str | None:
    """`path` as stored in a table: relative to the data root when it lies inside it."""
    if path is None:
        return None
    if settings.local_root is None:  # an object-store root: relative to its local copy
        inside = files.relative(settings, path)
        return str(path) if inside is None else inside
    resolved = Path(path).expanduser()
    resolved = resolved if resolved.is_absolute() else resolved.resolve()
    try:
        return PurePosixPath(resolved.relative_to(settings.local_root)).as_posix()
    except ValueError:
        return str(resolved)


def resolve_stored(settings: Settings, stored: str | None) -> str | None:
    """A path read from a table as a local path (relative ones are under the data root).

    With an object-store root the file is fetched into this process's copy when it has none
    (storage_schemas.files), so what another machine wrote can be read here."""
    if stored is None:
        return None
    path = Path(stored)
    if path.is_absolute() or "://" in stored:
        return str(files.local(settings, path))
    return str(files.local(settings, settings.local_path(stored)))
