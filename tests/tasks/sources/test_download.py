"""download against a loopback HTTP server: direct mp4, an HTML5 page with captions, a cut
connection, a 404, reruns; local files ingested in place."""

from __future__ import annotations

import http.server
import re
import threading
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import polars as pl
import pytest

from storage_schemas import io
from storage_schemas.core.errors import InputError
from tasks.sources.download import DownloadConfig, download_show, ingest_local, probe_media
from tasks.sources.manifest import ShowManifest, Source
from tests.tasks.media_factory import make_mp4

CAPTIONS_VTT = """WEBVTT

00:00:00.200 --> 00:00:01.500
Hello there
"""

PAGE = """<!DOCTYPE html><html><head><title>Episode page</title></head><body>
<video controls width="64">
  <source src="/media/page-video.mp4" type="video/mp4">
  <track kind="captions" src="/media/page-video.en.vtt" srclang="en" label="English">
</video></body></html>"""


@dataclass
class Site:
    """What the loopback server serves, and what it was asked for."""

    files: dict[str, tuple[bytes, str]] = field(default_factory=dict)
    # Paths whose every GET from byte 0 is cut off halfway (only a resumed GET completes):
    # yt-dlp's generic extractor reads the head of the url first, so "cut the first GET only"
    # would hit that probe instead of the download.
    cut: set[str] = field(default_factory=set)
    requests: Counter = field(default_factory=Counter)
    ranges: list[tuple[str, int]] = field(default_factory=list)  # (path, first byte) resumed
    url: str = ""

    def media_gets(self, *paths: str) -> int:
        return sum(n for (method, path), n in self.requests.items()
                   if method == "GET" and (path in paths if paths else path.endswith(".mp4")))


def _handler(site: Site) -> type[http.server.BaseHTTPRequestHandler]:
    class Handler(http.server.BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def log_message(self, *args: object) -> None:
            pass

        def _serve(self, body_too: bool) -> None:
            path = self.path.split("?")[0]
            site.requests[(self.command, path)] += 1
            if path not in site.files:
                self.send_error(404, "Not Found")
                return
            body, ctype = site.files[path]
            start, status = 0, 200
            match = re.match(r"bytes=(\d+)-", self.headers.get("Range", ""))
            if match:
                start, status = int(match.group(1)), 206
                if start:
                    site.ranges.append((path, start))
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Accept-Ranges", "bytes")
            self.send_header("Content-Length", str(len(body) - start))
            if status == 206:
                self.send_header("Content-Range", f"bytes {start}-{len(body) - 1}/{len(body)}")
            self.end_headers()
            if not body_too:
                return
            if self.command == "GET" and path in site.cut and start == 0:
                self.wfile.write(body[start:start + (len(body) - start) // 2])
                self.wfile.flush()
                self.close_connection = True
                return
            self.wfile.write(body[start:])

        def do_GET(self) -> None:
            self._serve(True)

        def do_HEAD(self) -> None:
            self._serve(False)

    return Handler


@pytest.fixture
def site(tmp_path: Path) -> Iterator[Site]:
    site = Site()
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _handler(site))
    site.url = f"http://127.0.0.1:{server.server_address[1]}"
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield site
    server.shutdown()
    server.server_close()


@pytest.fixture(scope="module")
def mp4_bytes(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    return make_mp4(tmp_path_factory.mktemp("media") / "clip.mp4", seconds=2.0).read_bytes()


FAST = DownloadConfig(retries=3, backoff_s=0.0, max_backoff_s=0.0, socket_timeout_s=5,
                      progress=False)


def _manifest(tmp_path: Path, urls: list[str]) -> ShowManifest:
    path = tmp_path / "show.toml"
    listed = ", ".join(f'"{u}"' for u in urls)
    path.write_text(f"""
[show]
name = "loop"
host = "Host"
host_side = "left"
[host_enrollment]
file = "host.wav"
[[sources]]
url = [{listed}]
""")
    return ShowManifest.load(path)


def test_direct_mp4_html5_page_cut_connection_and_404(site: Site, mp4_bytes: bytes,
                                                      tmp_path: Path, settings) -> None:
    site.files["/media/direct.mp4"] = (mp4_bytes, "video/mp4")
    site.files["/media/page-video.mp4"] = (mp4_bytes, "video/mp4")
    site.files["/media/page-video.en.vtt"] = (CAPTIONS_VTT.encode(), "text/vtt")
    site.files["/episode.html"] = (PAGE.encode(), "text/html; charset=utf-8")
    site.files["/media/flaky.mp4"] = (mp4_bytes, "video/mp4")
    site.cut.add("/media/flaky.mp4")
    urls = [f"{site.url}/media/direct.mp4", f"{site.url}/episode.html",
            f"{site.url}/media/missing.mp4", f"{site.url}/media/flaky.mp4"]
    manifest = _manifest(tmp_path, urls)

    rows = download_show(manifest, settings, FAST)
    io.write_partition("videos", rows, settings, show="loop")
    videos = io.read("videos", settings, show="loop")
    by_source = {r["source"]: r for r in videos.to_dicts()}
    assert len(videos) == 4

    direct = by_source[urls[0]]
    assert direct["status"] == "ok" and direct["has_audio"] and direct["duration_s"] > 1.5
    assert Path(direct["media_path"]).read_bytes() == mp4_bytes

    page = by_source[urls[1]]
    assert page["status"] == "ok", page["error"]
    assert page["captions_format"] == "vtt"
    assert Path(page["captions_path"]).read_text().strip().endswith("Hello there")
    assert page["info_path"] and Path(page["info_path"]).is_file()

    missing = by_source[urls[2]]
    assert missing["status"] == "failed" and "404" in missing["error"]

    flaky = by_source[urls[3]]
    assert flaky["status"] == "ok", flaky["error"]
    assert Path(flaky["media_path"]).read_bytes() == mp4_bytes  # resumed, complete
    assert flaky["sha256"] == direct["sha256"]
    # the retry resumed from the half that had arrived instead of starting over
    resumed = [start for path, start in site.ranges if path == "/media/flaky.mp4"]
    assert resumed and 0 < resumed[0] <= len(mp4_bytes) // 2

    # A rerun downloads nothing: every finished file is recognised by size and sha256 (the
    # failed source is tried again, as it should be).
    done = ("/media/direct.mp4", "/media/page-video.mp4", "/media/flaky.mp4")
    before = site.media_gets(*done)
    again = download_show(manifest, settings, FAST)
    assert site.media_gets(*done) == before
    assert site.requests[("GET", "/episode.html")] == 1
    assert sorted((r["video_id"], r["status"]) for r in again) == \
        sorted((r["video_id"], r["status"]) for r in rows)


def test_corrupted_download_is_fetched_again(site: Site, mp4_bytes: bytes, tmp_path: Path,
                                             settings) -> None:
    site.files["/media/direct.mp4"] = (mp4_bytes, "video/mp4")
    manifest = _manifest(tmp_path, [f"{site.url}/media/direct.mp4"])
    (row,) = download_show(manifest, settings, FAST)
    Path(row["media_path"]).write_bytes(b"\0" * len(mp4_bytes))  # same size, wrong content
    gets = site.media_gets()
    (again,) = download_show(manifest, settings, FAST)
    assert site.media_gets() > gets
    assert Path(again["media_path"]).read_bytes() == mp4_bytes


def test_local_files_are_hashed_in_place_with_sidecar_captions(tmp_path: Path,
                                                              mp4_bytes: bytes) -> None:
    folder = tmp_path / "videos"
    folder.mkdir()
    (folder / "ep1.mp4").write_bytes(mp4_bytes)
    (folder / "ep1.vtt").write_text(CAPTIONS_VTT)
    (folder / "ep2.mp4").write_bytes(b"this is not a video")
    make_mp4(folder / "ep3.mp4", audio=False)
    (tmp_path / "show.toml").write_text("""
[show]
name = "local"
host = "Host"
host_side = "right"
[host_enrollment]
video = "ep1"
start_s = 0.0
end_s = 1.0
[[sources]]
files = "videos/*.mp4"
""")
    manifest = ShowManifest.load(tmp_path / "show.toml")
    rows = {r["video_id"]: r for r in (ingest_local("local", s) for s in manifest.sources)}
    assert rows["ep1"]["status"] == "ok"
    assert rows["ep1"]["media_path"] == str((folder / "ep1.mp4").resolve())  # no copy
    assert rows["ep1"]["captions_path"] == str((folder / "ep1.vtt").resolve())
    assert rows["ep2"]["status"] == "failed" and "not a readable video" in rows["ep2"]["error"]
    assert rows["ep3"]["status"] == "ok" and rows["ep3"]["has_audio"] is False
    assert len(list(folder.iterdir())) == 4
    frame = pl.DataFrame([rows["ep1"]])
    assert frame["sha256"][0] == __import__("hashlib").sha256(mp4_bytes).hexdigest()


def test_probe_rejects_non_video(tmp_path: Path) -> None:
    bad = tmp_path / "x.mp4"
    bad.write_text("hello")
    with pytest.raises(InputError, match="x.mp4"):
        probe_media(bad)
    assert ingest_local("s", Source("local", str(tmp_path / "gone.mp4"), "gone"))["status"] \
        == "failed"


def test_download_task_retries_then_records_the_failure(prefect_harness, site: Site,
                                                        mp4_bytes: bytes, tmp_path: Path,
                                                        settings) -> None:
    from prefect import flow

    from flows.runtime import flow_environment
    from tasks.sources.download import DOWNLOAD_RETRIES, download

    site.files["/media/direct.mp4"] = (mp4_bytes, "video/mp4")
    manifest = _manifest(tmp_path, [f"{site.url}/media/direct.mp4",
                                    f"{site.url}/media/missing.mp4"])
    quick = download.with_options(retry_delay_seconds=0)

    @flow
    def fetch_all() -> list[dict]:
        return [quick(manifest.name, s, settings, FAST) for s in manifest.sources]

    with flow_environment(settings):
        ok, missing = fetch_all()
    assert ok["status"] == "ok"
    assert missing["status"] == "failed" and "404" in missing["error"]
    assert missing["attempts"] == DOWNLOAD_RETRIES + 1
    assert site.requests[("GET", "/media/missing.mp4")] == DOWNLOAD_RETRIES + 1


def test_collection_filters() -> None:
    import datetime as dt

    from tasks.sources.download import _flatten, _passes
    from tasks.sources.manifest import Filters

    window = Filters(date_after=dt.date(2019, 1, 1), date_before=dt.date(2019, 12, 31),
                     min_duration_s=60)
    assert _passes({"upload_date": "20190601", "duration": 300}, window)
    assert not _passes({"upload_date": "20181231", "duration": 300}, window)
    assert not _passes({"upload_date": "20200101", "duration": 300}, window)
    assert not _passes({"upload_date": "20190601", "duration": 30}, window)
    assert _passes({}, window)  # unknown metadata is not a reason to drop a video
    tabs = [{"_type": "playlist", "entries": [{"id": "a"}, {"id": "b"}]}, {"id": "c"}, None]
    assert [e["id"] for e in _flatten(tabs)] == ["a", "b", "c"]
