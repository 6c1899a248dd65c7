"""`poses` write/read throughput: the Delta tables (now) beside the former one-file layout.

Before: one Parquet file per partition (zstd), written under a temporary name and renamed over
`data.parquet`; read with a `**/data.parquet` hive scan. After: `storage_schemas.io` (a Delta
commit per partition replace; a scan of the current version). Both paths cast and check the
same declared invariants, so the difference is the table format alone.

    .venv/bin/python tests/benchmarks/bench_tables.py [--videos 20] [--frames 3000] [--repeat 3]

Prints `RESULT` lines side by side (rows/s by CPU time, best of --repeat; wall clock too) and
the after/before ratio of each.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from storage_schemas import get_table, io
from storage_schemas.core.settings import Settings
from storage_schemas.core.skeleton import N_KEYPOINTS

POSES = get_table("poses")
SHOW = "bench"


def poses_rows(video_id: str, n_frames: int, seed: int) -> pa.Table:
    """Two people x n_frames rows of one video (clips of 250 frames)."""
    rng = np.random.default_rng(seed)
    n = 2 * n_frames
    frame = np.tile(np.arange(n_frames, dtype=np.int32), 2)
    role = np.repeat(["host", "guest"], n_frames)
    clip = np.array([f"{video_id}-c{f // 250:04d}" for f in frame])

    def fixed(width: int, lo: float = -1.0, hi: float = 1.0) -> pa.FixedSizeListArray:
        values = rng.uniform(lo, hi, n * width).astype(np.float32)
        return pa.FixedSizeListArray.from_arrays(pa.array(values), width)

    return pa.table({
        "clip_id": pa.array(clip), "frame": pa.array(frame), "time_s": pa.array(frame / 25.0),
        "role": pa.array(role), "track_id": pa.array((role == "guest").astype(np.int32)),
        "shot": pa.array(np.zeros(n, np.int32)), "panel": pa.array(["full"] * n),
        "speaking": pa.array(role == "host"), "keypoints_2d": fixed(2 * N_KEYPOINTS),
        "keypoints_3d": fixed(3 * N_KEYPOINTS), "visibility": fixed(N_KEYPOINTS, 0.0, 1.0),
        "swap_repaired": pa.array(np.zeros(n, bool)), "implausible": pa.array(np.zeros(n, bool)),
        "source": pa.array(["mediapipe"] * n),
    })


# --- before: the former layout, kept here as the baseline ----------------------------------


def legacy_write(data: pa.Table, root: Path, video_id: str) -> None:
    partition = {"show": SHOW, "video_id": video_id}
    conformed = io.conform(POSES, data, partition)
    io.check_invariants(POSES, conformed, partition)
    folder = root / "tables" / "poses" / f"show={SHOW}" / f"video_id={video_id}"
    folder.mkdir(parents=True, exist_ok=True)
    temp = folder / f".tmp-{uuid.uuid4().hex}.parquet"
    pq.write_table(conformed, temp, compression="zstd")
    temp.replace(folder / "data.parquet")


def legacy_scan(root: Path) -> pl.LazyFrame:
    return pl.scan_parquet(f"{root}/tables/poses/*/*/data.parquet", hive_partitioning=True,
                           hive_schema={"show": pl.String(), "video_id": pl.String()}
                           ).select(POSES.column_names)


# --- measuring --------------------------------------------------------------------------------


def timed(fn) -> tuple[float, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.process_time() - cpu, time.perf_counter() - wall


def _runs(tables: dict[str, pa.Table], legacy_root: Path, settings: Settings) -> dict:
    """The measured steps of each side: write every video, read all, read one video."""
    return {
        "before": {
            "write": lambda: [legacy_write(t, legacy_root, v) for v, t in tables.items()],
            "read_all": lambda: legacy_scan(legacy_root).collect(),
            "read_one": lambda: legacy_scan(legacy_root).filter(
                pl.col("video_id") == "v000").collect(),
        },
        "after": {
            "write": lambda: [io.write_partition(POSES, t, settings, show=SHOW, video_id=v)
                              for v, t in tables.items()],
            "read_all": lambda: io.scan(POSES, settings).collect(),
            "read_one": lambda: io.scan(POSES, settings).filter(
                pl.col("video_id") == "v000").collect(),
        },
    }


def bench(videos: int, frames: int, repeat: int) -> dict[str, dict[str, float]]:
    tables = {f"v{i:03d}": poses_rows(f"v{i:03d}", frames, i) for i in range(videos)}
    total = sum(t.num_rows for t in tables.values())
    results: dict[str, dict[str, float]] = {"before": {}, "after": {}}
    for _ in range(repeat):
        base = Path(tempfile.mkdtemp(prefix="bench-tables-"))
        try:
            legacy_root, settings = base / "legacy", Settings(data_root=str(base / "delta"))
            runs = _runs(tables, legacy_root, settings)
            for side, steps in runs.items():
                for step, fn in steps.items():
                    cpu, wall = timed(fn)
                    rows = total if step != "read_one" else tables["v000"].num_rows
                    for key, seconds in ((f"{step}_rows_per_cpu_s", cpu),
                                         (f"{step}_rows_per_wall_s", wall)):
                        rate = rows / max(seconds, 1e-9)
                        results[side][key] = max(results[side].get(key, 0.0), rate)
            assert io.scan(POSES, settings).select(pl.len()).collect().item() == total
        finally:
            shutil.rmtree(base, ignore_errors=True)
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--videos", type=int, default=20)
    parser.add_argument("--frames", type=int, default=3000, help="frames per video (x2 people)")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    results = bench(args.videos, args.frames, args.repeat)
    print(f"# poses: {args.videos} videos x {2 * args.frames} rows, best of {args.repeat}")
    for key in results["after"]:
        before, after = results["before"][key], results["after"][key]
        print(f"RESULT poses_{key}_before={before:.0f} rows/s   "
              f"RESULT poses_{key}_after={after:.0f} rows/s   "
              f"RESULT poses_{key}_ratio={after / before:.2f} x")


if __name__ == "__main__":
    main()
