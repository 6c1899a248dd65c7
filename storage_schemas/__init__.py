"""Every table gesturebot writes, declared once (docs/architecture.md, rule 5).

``TABLES[name]`` is the `TableSpec`; `storage_schemas.io` is the one writer and reader.
"""

from storage_schemas import (
    clip_poses,
    clips,
    normalization_stats,
    poses,
    poses_normalized,
    samples,
    segmentations,
    video_poses,
    videos,
    words,
)
from storage_schemas.core.errors import UnknownTableError
from storage_schemas.table import TableSpec

TABLES: dict[str, TableSpec] = {
    module.TABLE.name: module.TABLE
    for module in (videos, clips, segmentations, words, video_poses, clip_poses, poses,
                   poses_normalized, normalization_stats, samples)
}


def get_table(name: str) -> TableSpec:
    try:
        return TABLES[name]
    except KeyError:
        raise UnknownTableError(
            f"unknown table {name!r}; known tables: {', '.join(sorted(TABLES))}"
        ) from None


__all__ = ["TABLES", "TableSpec", "get_table"]
