"""The data root's files (media, episodes, models, checkpoints, reports) on any storage.

A local data root is the files themselves: every function here is then a no-op. An
object-store data root (`s3://bucket/prefix`) holds each file at `<data root>/<path>`, `<path>`
being what the tables store (`layout.relative_to_root`). A process works on a local copy
under its own working folder (`Settings.local_path`: `./data/mirror-<digest of the root>`,
one per machine and per worker): a stage `publish`es what it wrote, and a stage that reads a
file another task wrote `local`izes it first (fetching it when this machine has no copy), so
no task depends on another task's local disk.

A path handed from one task to another (a video's media file, an episode folder) names the
sender's copy; `local` re-roots it under this process's copy by the mirror folder's name
(`mirror-<digest>`, the same on every machine for one data root).
"""

from __future__ import annotations

import logging
import os
import threading
from pathlib import Path, PurePosixPath
from typing import Any

from storage_schemas.core.errors import StorageError
from storage_schemas.core.settings import Settings

log = logging.getLogger(__name__)

_FILESYSTEMS: dict[tuple[str, str | None], Any] = {}
_LOCK = threading.Lock()


def _filesystem(settings: Settings) -> Any:
    """The fsspec filesystem of the data root (s3fs for s3://), endpoint from the settings."""
    protocol = settings.data_root.partition("://")[0]
    key = (protocol, settings.s3_endpoint_url)
    with _LOCK:
        if key not in _FILESYSTEMS:
            import fsspec

            options: dict[str, Any] = {}
            if protocol in ("s3", "s3a") and settings.s3_endpoint_url:
                options["client_kwargs"] = {"endpoint_url": settings.s3_endpoint_url}
            # skip_instance_cache: our own cache is keyed on the endpoint; fsspec's would also
            # hand one event loop's client to a forked pose worker.
            _FILESYSTEMS[key] = fsspec.filesystem(protocol, skip_instance_cache=True,
                                                  **options)
        return _FILESYSTEMS[key]


def relative(settings: Settings, path: str | Path) -> str | None:
    """`path` relative to the data root's local copy (any machine's), or None if outside it."""
    parts = PurePosixPath(Path(path).as_posix()).parts
    name = settings.mirror_name
    if name in parts:
        rest = parts[parts.index(name) + 1:]
        return PurePosixPath(*rest).as_posix() if rest else ""
    return None


def remote(settings: Settings, path: str | Path) -> str:
    """The object-store URI of a file under the data root's local copy."""
    inside = relative(settings, path)
    if inside is None:
        raise StorageError(f"{path} is not under the local copy of {settings.data_root} "
                           f"({settings.local_path()}): write data-root files through "
                           "storage_schemas.layout")
    return f"{settings.data_root.rstrip('/')}/{inside}" if inside else settings.data_root


def local(settings: Settings, path: str | Path) -> Path:
    """`path` as a file or folder of this process's copy, fetched when this copy lacks it.

    A local data root, or a path outside the data root: `path` itself."""
    if settings.is_local:
        return Path(path)
    inside = relative(settings, path)
    if inside is None:
        return Path(path)
    here = settings.local_path(inside) if inside else settings.local_path()
    if not here.exists():
        fetch(settings, here)
    return here


def fetch(settings: Settings, path: Path) -> None:
    """Download the object (or every object under the folder) at `path` into the local copy."""
    fs = _filesystem(settings)
    source = remote(settings, path)
    found = fs.find(source.rstrip("/"), withdirs=False, detail=False)
    prefix = source.partition("://")[2].rstrip("/")
    if not found:
        return  # absent on the store too: the caller sees a missing file and says so
    for key in found:
        tail = key[len(prefix):].lstrip("/")
        target = path / tail if tail else path
        target.parent.mkdir(parents=True, exist_ok=True)
        temp = target.with_name(f".tmp-{target.name}")
        fs.get_file(key, str(temp))
        # The copy carries the object's time: `publish` then knows it is not newer.
        stamp = _modified(fs.info(key))
        if stamp is not None:
            os.utime(temp, (stamp, stamp))
        temp.replace(target)  # atomic: a reader never sees half a file


def _modified(info: dict[str, Any]) -> float | None:
    stamp = info.get("LastModified") or info.get("mtime")
    return stamp.timestamp() if hasattr(stamp, "timestamp") else None


def publish(settings: Settings, *paths: str | Path) -> None:
    """Upload files or folders of the local copy to the object store.

    A local data root: nothing to do. Folders are uploaded file by file. As `aws s3 sync`
    does, a file is left alone when its object has the same size and is not older than the
    file (a fetched copy carries its object's time), so publishing a folder again uploads only
    what was written since."""
    if settings.is_local:
        return
    fs = _filesystem(settings)
    for path in map(Path, paths):
        files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
        for file in files:
            if file.name.startswith(".tmp-"):
                continue  # another writer's file in progress
            target = remote(settings, file)
            stat = file.stat()
            try:
                info = fs.info(target)
            except FileNotFoundError:
                info = None
            if info is not None and info.get("size") == stat.st_size:
                stamp = _modified(info)
                if stamp is not None and stat.st_mtime <= stamp + 1.0:
                    continue
            fs.put_file(str(file), target)


def exists(settings: Settings, path: str | Path) -> bool:
    """Whether the data root holds `path` (the object store for a remote root)."""
    if settings.is_local:
        return Path(path).exists()
    return bool(_filesystem(settings).exists(remote(settings, path)))


def refresh(settings: Settings, path: str | Path) -> Path:
    """`path` of this process's copy, replaced by the store's object when that one differs
    (another size, or newer): a file that another machine rewrote since this one last saw it
    (a training checkpoint after a worker died mid-run) is read fresh. A local data root, or
    nothing on the store: `path` as it is."""
    path = Path(path)
    if settings.is_local or relative(settings, path) is None:
        return path
    try:
        info = _filesystem(settings).info(remote(settings, path))
    except FileNotFoundError:
        return path
    if path.is_file():
        stat = path.stat()
        stamp = _modified(info)
        if info.get("size") == stat.st_size and (stamp is None or stamp <= stat.st_mtime + 1.0):
            return path
    fetch(settings, path)
    return path


class BackgroundPublisher:
    """Uploads files that are rewritten again and again (a checkpoint after every epoch) in a
    background thread, so the writer never waits for the store.

    `offer(path)` after each rewrite returns at once; a file rewritten while its upload runs
    is uploaded again when that upload ends (only the newest version: the ones in between are
    skipped). `close()` waits and uploads what is left; an upload error of the background
    thread is logged and the file stays due, so `close()` raises it if it persists. A local
    data root: nothing to do.
    """

    def __init__(self, settings: Settings) -> None:
        self._settings = settings
        self._due: set[Path] = set()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None

    def offer(self, path: str | Path) -> None:
        if self._settings.is_local:
            return
        with self._lock:
            self._due.add(Path(path))
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="publish", daemon=True)
                self._thread.start()

    def _run(self) -> None:
        while True:
            with self._lock:
                if not self._due:
                    self._thread = None
                    return
                batch, self._due = self._due, set()
            for path in sorted(batch):
                try:
                    _put(self._settings, path)
                except Exception as exc:  # noqa: BLE001 - kept due; close() raises it
                    log.warning("upload of %s failed (%s); retried at the end", path, exc)
                    with self._lock:
                        self._due.add(path)
                    return self._stop()

    def _stop(self) -> None:
        with self._lock:
            self._thread = None

    def close(self) -> None:
        """Wait for the upload in flight, then upload whatever is still due (errors raise)."""
        with self._lock:
            thread = self._thread
        if thread is not None:
            thread.join()
        with self._lock:
            batch, self._due = self._due, set()
        for path in sorted(batch):
            _put(self._settings, path)

    def __enter__(self) -> BackgroundPublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _put(settings: Settings, path: Path) -> None:
    """Upload one file of the local copy as it is now (a rewrite may follow: read a copy that
    the writer's atomic replace cannot change under us)."""
    if not path.is_file():
        return
    with path.open("rb") as handle:  # this inode: an os.replace by the writer leaves it whole
        _filesystem(settings).pipe_file(remote(settings, path), handle.read())
