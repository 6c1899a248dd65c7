"""The download stage against a loopback HTTP server, through the real Prefect tasks: direct mp4,
an HTML5 page with captions, a cut connection, a 404 (not retried), a 503 (retried, attempts
counted), an endless, an oversized and a slow response (capped), duplicates, reruns; local files
ingested in place."""

from __future__ import annotations

import datetime as dt
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import polars as pl
import pytest
from prefect import flow, unmapped

from flows.runtime import flow_environment
from storage_schemas import io, layout
from storage_schemas.core.errors import InputError
from storage_schemas.core.settings import Settings
from tasks.sources.download import DOWNLOAD_RETRIES, download, list_sources, write_videos
from tasks.sources.listing import flatten_entries, passes_filters, unique_sources
from tasks.sources.local import ingest_local
from tasks.sources.manifest import Filters, ShowManifest, Source
from tasks.sources.probe import probe_media
from tasks.sources.ytdlp import DownloadConfig, http_status, is_permanent
from tests.loopback import Site, serve_site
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

FAST = DownloadConfig(retries=3, backoff_s=0.0, max_backoff_s=0.0, socket_timeout_s=5,
                      progress=False)


@pytest.fixture
def site() -> Iterator[Site]:
    with serve_site() as running:
        yield running


@pytest.fixture(scope="module")
def mp4_bytes(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    return make_mp4(tmp_path_factory.mktemp("media") / "clip.mp4", seconds=2.0).read_bytes()


def _manifest(tmp_path: Path, urls: list[str], extra: str = "") -> ShowManifest:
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
{extra}""")
    (tmp_path / "host.wav").write_bytes(b"RIFF")
    return ShowManifest.load(path)


@flow
def fetch_show(manifest: ShowManifest, settings: Settings,
               config: DownloadConfig) -> list[dict[str, Any]]:
    """The build's first steps: list the sources, download each (the real task, no waits
    between Prefect retries), write `videos`."""
    singles, failures = list_sources(manifest, config)
    quick = download.with_options(retry_delay_seconds=0, retry_jitter_factor=None)
    rows = [f.result() for f in quick.map(manifest.name, singles, unmapped(settings),
                                              unmapped(config))]
    write_videos(manifest.name, [*failures, *rows], settings)
    return rows


def fetch(manifest: ShowManifest, settings: Settings,
          config: DownloadConfig = FAST) -> dict[str, dict[str, Any]]:
    with flow_environment(settings):
        rows = fetch_show(manifest, settings, config)
    return {r["source"]: r for r in rows}


def test_direct_mp4_html5_page_cut_connection_and_404(prefect_harness, site: Site,
                                                      mp4_bytes: bytes, tmp_path: Path,
                                                      settings: Settings) -> None:
    site.files["/media/direct.mp4"] = (mp4_bytes, "video/mp4")
    site.files["/media/page-video.mp4"] = (mp4_bytes, "video/mp4")
    site.files["/media/page-video.en.vtt"] = (CAPTIONS_VTT.encode(), "text/vtt")
    site.files["/episode.html"] = (PAGE.encode(), "text/html; charset=utf-8")
    site.files["/media/flaky.mp4"] = (mp4_bytes, "video/mp4")
    site.cut.add("/media/flaky.mp4")
    urls = [f"{site.url}/media/direct.mp4", f"{site.url}/episode.html",
            f"{site.url}/media/missing.mp4", f"{site.url}/media/flaky.mp4"]
    manifest = _manifest(tmp_path, urls)

    rows = fetch(manifest, settings)
    videos = io.read("videos", settings, show="loop")
    by_source = {r["source"]: r for r in videos.to_dicts()}
    assert len(videos) == 4
    for row in by_source.values():  # stored relative to the data root (a copy keeps working)
        for column in ("media_path", "captions_path", "info_path"):
            if row[column] is not None:
                assert not Path(row[column]).is_absolute(), (column, row[column])
                row[column] = layout.resolve_stored(settings, row[column])

    direct = by_source[urls[0]]
    assert direct["status"] == "ok" and direct["has_audio"] and direct["duration_s"] > 1.5
    assert Path(direct["media_path"]).read_bytes() == mp4_bytes
    assert direct["attempts"] == 1

    page = by_source[urls[1]]
    assert page["status"] == "ok", page["error"]
    assert page["captions_format"] == "vtt"
    assert Path(page["captions_path"]).read_text().strip().endswith("Hello there")
    assert page["info_path"] and Path(page["info_path"]).is_file()

    # A 404 is permanent: recorded at once, one request, not DOWNLOAD_RETRIES more.
    missing = by_source[urls[2]]
    assert missing["status"] == "failed" and "404" in missing["error"]
    assert missing["attempts"] == 1
    assert site.gets("/media/missing.mp4") == 1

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
    again = fetch(manifest, settings)
    assert site.media_gets(*done) == before
    assert site.gets("/episode.html") == 1
    assert sorted((r["video_id"], r["status"]) for r in again.values()) == \
        sorted((r["video_id"], r["status"]) for r in rows.values())


def test_a_transient_error_is_retried_and_attempts_counts_the_tries(
        prefect_harness, site: Site, mp4_bytes: bytes, tmp_path: Path,
        settings: Settings) -> None:
    site.files["/media/busy.mp4"] = (mp4_bytes, "video/mp4")
    site.fail_first["/media/busy.mp4"] = (2, 503)  # two tries answered 503, the third served
    site.files["/media/down.mp4"] = (mp4_bytes, "video/mp4")
    site.fail_first["/media/down.mp4"] = (100, 503)  # never served
    urls = [f"{site.url}/media/busy.mp4", f"{site.url}/media/down.mp4"]
    no_inner_retries = DownloadConfig(retries=0, backoff_s=0.0, max_backoff_s=0.0,
                                      socket_timeout_s=5, progress=False)
    rows = fetch(_manifest(tmp_path, urls), settings, no_inner_retries)
    busy, down = rows[urls[0]], rows[urls[1]]
    assert busy["status"] == "ok" and busy["attempts"] == 3, busy
    assert down["status"] == "failed" and "503" in down["error"]
    assert down["attempts"] == DOWNLOAD_RETRIES + 1


def test_endless_oversized_and_slow_downloads_are_capped(prefect_harness, site: Site,
                                                         mp4_bytes: bytes, tmp_path: Path,
                                                         settings: Settings) -> None:
    site.endless.add("/media/endless.mp4")  # 200, no Content-Length, never ends
    site.files["/media/big.mp4"] = (mp4_bytes + bytes(2 << 20), "video/mp4")  # 2 MiB announced
    site.slow.add("/media/slow.mp4")  # 1 KiB every 0.2 s, no Content-Length
    site.files["/media/fine.mp4"] = (mp4_bytes, "video/mp4")
    urls = [f"{site.url}/media/{name}.mp4" for name in ("endless", "big", "slow", "fine")]
    capped = DownloadConfig(retries=3, backoff_s=0.0, max_backoff_s=0.0, socket_timeout_s=5,
                            progress=False, max_filesize_mb=1.0, deadline_s=3.0)
    started = time.monotonic()
    rows = fetch(_manifest(tmp_path, urls), settings, capped)
    took = time.monotonic() - started
    endless, big, slow, fine = (rows[u] for u in urls)

    assert endless["status"] == "failed" and "max_filesize_mb=1" in endless["error"], endless
    # stopped near the cap (the rest sat in socket buffers), not at the site's 256 MiB limit
    assert site.streamed["/media/endless.mp4"] < 64 * 1024 * 1024
    assert big["status"] == "failed" and "max-filesize" in big["error"], big
    assert site.gets("/media/big.mp4") >= 1
    assert slow["status"] == "failed" and "deadline_s=3" in slow["error"], slow
    # Caps are permanent: one attempt each, not DOWNLOAD_RETRIES more.
    assert (endless["attempts"], big["attempts"], slow["attempts"]) == (1, 1, 1)
    assert fine["status"] == "ok"
    assert took < 60
    # Nothing half-downloaded is left to resume into the same cap next time.
    media = Path(settings.data_root) / "media" / "loop"
    assert not [p for p in media.rglob("*.part")]


def test_duplicate_sources_are_fetched_once_and_the_show_goes_on(
        prefect_harness, site: Site, mp4_bytes: bytes, tmp_path: Path,
        settings: Settings) -> None:
    site.files["/media/direct.mp4"] = (mp4_bytes, "video/mp4")
    url = f"{site.url}/media/direct.mp4"
    manifest = _manifest(tmp_path, [url, url],
                         extra=f'[[sources]]\nurl = "{url}"\n')
    assert len(manifest.sources) == 1 and len(manifest.duplicates) == 2
    # A playlist that overlaps the ids of other entries is expanded, then de-duplicated too.
    youtube = [Source("youtube", f"https://www.youtube.com/watch?v={v}", v)
               for v in ("aaaaaaaaaaa", "bbbbbbbbbbb", "aaaaaaaaaaa")]
    kept, left_out = unique_sources([*youtube,
                                     Source("youtube", "https://youtu.be/bbbbbbbbbbb",
                                            "bbbbbbbbbbb")])
    assert [s.video_id for s in kept] == ["aaaaaaaaaaa", "bbbbbbbbbbb"]
    assert [d.video_id for d in left_out] == ["aaaaaaaaaaa", "bbbbbbbbbbb"]

    rows = fetch(manifest, settings)
    assert [r["status"] for r in rows.values()] == ["ok"]
    assert io.read("videos", settings, show="loop").height == 1
    assert site.gets("/media/direct.mp4") >= 1


def test_corrupted_download_is_fetched_again(prefect_harness, site: Site, mp4_bytes: bytes,
                                             tmp_path: Path, settings: Settings) -> None:
    site.files["/media/direct.mp4"] = (mp4_bytes, "video/mp4")
    manifest = _manifest(tmp_path, [f"{site.url}/media/direct.mp4"])
    (row,) = fetch(manifest, settings).values()
    Path(row["media_path"]).write_bytes(b"\0" * len(mp4_bytes))  # same size, wrong content
    gets = site.media_gets()
    (again,) = fetch(manifest, settings).values()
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
    with pytest.raises(InputError, match="not a readable video"):
        probe_media(tmp_path)
    assert ingest_local("s", Source("local", str(tmp_path / "gone.mp4"), "gone"))["status"] \
        == "failed"


def test_permanent_and_transient_http_errors() -> None:
    from yt_dlp.utils import DownloadError as YtDlpError

    assert http_status(YtDlpError("ERROR: [generic] Unable to download webpage: HTTP Error "
                                  "404: Not Found (caused by <HTTPError 404: Not Found>)")) == 404
    assert is_permanent(YtDlpError("HTTP Error 403: Forbidden"))
    assert is_permanent(YtDlpError("ERROR: Unsupported URL: http://127.0.0.1/x"))
    for transient in ("HTTP Error 503: Service Unavailable", "HTTP Error 429: Too Many",
                      "HTTP Error 408: Request Timeout", "[Errno 111] Connection refused"):
        assert not is_permanent(YtDlpError(transient)), transient


def test_collection_filters() -> None:
    window = Filters(date_after=dt.date(2019, 1, 1), date_before=dt.date(2019, 12, 31),
                     min_duration_s=60)
    assert passes_filters({"upload_date": "20190601", "duration": 300}, window)
    assert not passes_filters({"upload_date": "20181231", "duration": 300}, window)
    assert not passes_filters({"upload_date": "20200101", "duration": 300}, window)
    assert not passes_filters({"upload_date": "20190601", "duration": 30}, window)
    assert passes_filters({}, window)  # unknown metadata is not a reason to drop a video
    tabs = [{"_type": "playlist", "entries": [{"id": "a"}, {"id": "b"}]}, {"id": "c"}, None]
    assert [e["id"] for e in flatten_entries(tabs)] == ["a", "b", "c"]


def test_an_unchanged_video_keeps_its_ingestion_time_and_commits_nothing(settings: Settings
                                                                         ) -> None:
    """A rebuild writes the same `videos` rows: nothing is committed, so what reads the
    partition (the dataset report) stays cached. A changed row takes the new time."""
    from storage_schemas.videos import TABLE as VIDEOS
    from tasks.sources.download import keep_ingestion_times

    first = dt.datetime(2026, 1, 1, tzinfo=dt.UTC)
    later = first + dt.timedelta(hours=1)

    def row(video_id: str, when: dt.datetime, error: str = "gone") -> dict[str, Any]:
        return VIDEOS.row(show="tiny", video_id=video_id, source=f"https://x.test/{video_id}",
                          source_kind="url", status="failed", error=error, attempts=1,
                          ingested_at=when)

    written = io.write_partition("videos", [row("a", first), row("b", first)], settings,
                                 show="tiny")
    again = keep_ingestion_times("tiny", [row("a", later), row("b", later, "404")], settings)
    result = io.write_partition("videos", again, settings, show="tiny")
    stored = {r["video_id"]: r["ingested_at"] for r in io.read("videos", settings).to_dicts()}
    assert stored == {"a": first, "b": later}
    assert result.committed
    unchanged = keep_ingestion_times("tiny", [row("a", later), row("b", later, "404")],
                                     settings)
    assert not io.write_partition("videos", unchanged, settings, show="tiny").committed
    assert written.fingerprint != result.fingerprint
