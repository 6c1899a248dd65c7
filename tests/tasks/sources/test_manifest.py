"""Show manifests: the shipped examples load; every mistake names the file and the field."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import pytest

from storage_schemas.core.errors import ConfigError
from tasks.sources.manifest import (
    ShowManifest,
    sidecar_captions,
    synth_manifest_text,
    url_video_id,
    video_id_of,
)
from tests.helpers import REPO_ROOT

SHOWS = REPO_ROOT / "infra" / "shows"

BASE = """
[show]
name = "demo"
host = "Host Name"
host_side = "left"

[host_enrollment]
file = "host.wav"
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "demo.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(("show", "channel"), [
    ("ellen", "https://www.youtube.com/@TheEllenShow"),
    ("fallon", "https://www.youtube.com/@fallontonight"),
])
def test_real_show_manifests_use_the_channel_and_a_filter(show: str, channel: str) -> None:
    # The host's recording is the user's to make: it is not in the repository.
    manifest = ShowManifest.load(SHOWS / f"{show}.toml", check_files=False)
    assert manifest.name == show
    assert [(s.kind, s.location) for s in manifest.sources] == [("channel", channel)]
    assert manifest.filters.max_videos and manifest.filters.date_after
    assert manifest.host_side in ("left", "right")
    assert manifest.enrollment.file is not None


def test_synth_manifest() -> None:
    manifest = ShowManifest.load(SHOWS / "synth.toml")
    assert manifest.enrollment.generated
    assert manifest.sources[0].kind == "synth" and manifest.sources[0].options["n_episodes"] >= 1


def test_a_generated_synth_manifest_loads_with_its_extra_sections(tmp_path: Path) -> None:
    text = synth_manifest_text("small", "A Small Show", episodes=3, seed=4, min_duration_s=10,
                               max_duration_s=12.5, header="# made here",
                               sections="[train]\nmax_epochs = 7")
    assert text.startswith("# made here\n[show]")
    path = tmp_path / "small.toml"
    path.write_text(text)
    manifest = ShowManifest.load(path)
    assert (manifest.name, manifest.title, manifest.enrollment.generated) == (
        "small", "A Small Show", True)
    (source,) = manifest.sources
    assert (source.options["episodes"], source.options["seed"]) == (3, 4)
    assert (source.options["min_duration_s"], source.options["max_duration_s"]) == (10.0, 12.5)
    assert manifest.config.train.max_epochs == 7


def test_all_source_kinds_and_settings(tmp_path: Path) -> None:
    (tmp_path / "videos").mkdir()
    for name in ("a.mp4", "b.mp4", "b.en.vtt", "notes.txt"):
        (tmp_path / "videos" / name).write_text("x")
    path = write(tmp_path, BASE + """
[segmentation]
min_clip_s = 0.5
windows_s = [1.2]

[filters]
max_videos = 3
date_after = 2019-01-01
date_before = "2019-12-31"

[[sources]]
youtube = ["dQw4w9WgXcQ", "https://youtu.be/9bZkp7q19f0"]

[[sources]]
url = "https://example.org/media/Episode%201.mp4"

[[sources]]
playlist = "https://www.youtube.com/playlist?list=PL123"

[[sources]]
files = "videos/*.mp4"
""")
    m = ShowManifest.load(path, check_files=False)
    assert m.segmentation.min_clip_s == 0.5 and m.segmentation.windows_s == (1.2,)
    assert m.segmentation.guests == 1  # the default: one guest
    two = ShowManifest.load(write(tmp_path, BASE.replace('host_side = "left"',
                                                         'host_side = "left"\nguests = 2')
                                  + '[[sources]]\nyoutube = "dQw4w9WgXcQ"'),
                            check_files=False)
    assert two.segmentation.guests == 2
    assert m.filters.date_after == dt.date(2019, 1, 1)
    assert m.filters.date_before == dt.date(2019, 12, 31)
    kinds = [(s.kind, s.video_id) for s in m.sources]
    assert kinds[:2] == [("youtube", "dQw4w9WgXcQ"), ("youtube", "9bZkp7q19f0")]
    assert kinds[2][0] == "url" and kinds[2][1].startswith("Episode-1-")
    assert kinds[3] == ("playlist", None)
    assert kinds[4:] == [("local", "a"), ("local", "b")]
    assert m.sources[4].captions is None
    assert m.sources[5].captions == (tmp_path / "videos" / "b.en.vtt").resolve()
    assert m.enrollment.file == (tmp_path / "host.wav").resolve()
    with pytest.raises(ConfigError, match=r"demo.toml \[host_enrollment\] file.*does not exist"):
        m.enrollment_file()


@pytest.mark.parametrize(("snippet", "message"), [
    ('[show]\nname = "bad/name"\nhost = "H"\nhost_side = "left"\n[host_enrollment]\n'
     'file = "h.wav"\n[[sources]]\nyoutube = "dQw4w9WgXcQ"', r"\[show\] name.*path component"),
    (BASE.replace('"left"', '"center"') + '[[sources]]\nyoutube = "dQw4w9WgXcQ"',
     r"host_side='center'.*left"),
    (BASE, r"no \[\[sources\]\]"),
    (BASE.replace('host_side = "left"', 'host_side = "left"\nguests = 0')
     + '[[sources]]\nyoutube = "dQw4w9WgXcQ"', r"\[show\] guests=0.*from 1 to 4"),
    (BASE + '[segmentation]\nguests = 2\n[[sources]]\nyoutube = "dQw4w9WgXcQ"',
     r"\[segmentation\].*guests.*belongs to the \[show\] table"),
    (BASE + '[[sources]]\nyoutube = "short"', r"\[\[sources\]\] #1 youtube.*not a YouTube"),
    (BASE + '[[sources]]\nyoutube = "dQw4w9WgXcQ"\nurl = "https://x.org/a.mp4"',
     "exactly one of"),
    (BASE + '[[sources]]\nfiles = "nothing/*.mp4"', "matches no video file"),
    (BASE + '[[sources]]\nchannel = "TheEllenShow"', "must be an http"),
    (BASE + '[filters]\nmax_videos = 0\n[[sources]]\nyoutube = "dQw4w9WgXcQ"',
     r"\[filters\].*max_videos=0"),
    (BASE + '[filters]\ndate_after = "2020-13-01"\n[[sources]]\nyoutube = "dQw4w9WgXcQ"',
     "YYYY-MM-DD"),
    (BASE + '[filters]\ndate_after = 2021-01-01\ndate_before = 2020-01-01\n'
            '[[sources]]\nyoutube = "dQw4w9WgXcQ"', "is after"),
    (BASE + '[segmentation]\nhop = 1\n[[sources]]\nyoutube = "dQw4w9WgXcQ"',
     r"\[segmentation\].*unknown.*hop"),
    (BASE + '[segmentation]\nmin_clip_s = 30\n[[sources]]\nyoutube = "dQw4w9WgXcQ"',
     r"\[segmentation\].*min_clip_s"),
    (BASE.replace('file = "host.wav"', 'video = "dQw4w9WgXcQ"')
     + '[[sources]]\nyoutube = "dQw4w9WgXcQ"', "start_s and end_s"),
    (BASE.replace('file = "host.wav"', 'file = "h.wav"\ngenerated = true')
     + '[[sources]]\nyoutube = "dQw4w9WgXcQ"', "exactly one of `file`"),
    (BASE + '[extra]\n[[sources]]\nyoutube = "dQw4w9WgXcQ"', r"unknown keys \['extra'\]"),
    ("not toml = = =", "not valid TOML"),
])
def test_errors_name_file_and_field(tmp_path: Path, snippet: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as caught:
        ShowManifest.load(write(tmp_path, snippet))
    assert "demo.toml" in str(caught.value)


def test_missing_manifest(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        ShowManifest.load(tmp_path / "nope.toml")


def test_duplicate_local_ids_are_refused(tmp_path: Path) -> None:
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "ep1.mp4").write_text("x")
    path = write(tmp_path, BASE + '[[sources]]\nfiles = ["a/*.mp4", "b/*.mp4"]')
    with pytest.raises(ConfigError, match="two files give video id 'ep1'"):
        ShowManifest.load(path)


def test_ids() -> None:
    assert video_id_of("https://www.youtube.com/watch?v=dQw4w9WgXcQ&t=42") == "dQw4w9WgXcQ"
    assert video_id_of("https://www.youtube.com/shorts/dQw4w9WgXcQ") == "dQw4w9WgXcQ"
    assert video_id_of("https://example.org/watch?v=dQw4w9WgXcQ") is None
    a, b = url_video_id("http://h/x/clip.mp4"), url_video_id("http://h/y/clip.mp4")
    assert a != b and a.startswith("clip-") and url_video_id("http://h/x/clip.mp4") == a


def test_sidecar_prefers_json3_then_exact_stem(tmp_path: Path) -> None:
    media = tmp_path / "show.mp4"
    media.write_text("x")
    assert sidecar_captions(media) is None
    (tmp_path / "show.srt").write_text("x")
    (tmp_path / "show.extra.vtt").write_text("x")  # another video's stem, not a language
    assert sidecar_captions(media) == tmp_path / "show.srt"
    (tmp_path / "show.en.json3").write_text("x")
    assert sidecar_captions(media) == tmp_path / "show.en.json3"


def test_a_synth_source_with_two_guests_segments_its_episodes_with_two(tmp_path) -> None:
    from tasks.sources.plan import synth_config, video_guests

    text = (SHOWS / "synth.toml").read_text().replace(
        "synth = { n_episodes = 4, seed = 0 }", "synth = { n_episodes = 2, seed = 0, guests = 2 }")
    path = tmp_path / "panel.toml"
    path.write_text(text)
    manifest = ShowManifest.load(path)
    # The show says one guest; the source's own option says two: its episodes have two.
    assert manifest.config.segmentation.guests == 1
    (source,) = manifest.sources
    assert source.options["guests"] == 2 and source.guests == 2
    config = synth_config(manifest.name, source.options)
    assert video_guests(manifest, []) == {config.video_id(0): 2, config.video_id(1): 2}
    # An entry's `guests` below what its episodes are generated with is a mistake.
    path.write_text(text.replace("guests = 2 }", "guests = 2 }\nguests = 1"))
    with pytest.raises(ConfigError, match=r"guests = 1 but synth guests = 2"):
        ShowManifest.load(path)


def test_a_sources_entry_says_its_own_guests(tmp_path: Path) -> None:
    from tasks.sources.manifest import Source
    from tasks.sources.plan import video_guests

    (tmp_path / "host.wav").write_bytes(b"x")
    manifest = ShowManifest.load(write(tmp_path, BASE + """
[[sources]]
youtube = ["dQw4w9WgXcQ", "9bZkp7q19f0"]

[[sources]]
youtube = "aaaaaaaaaaa"
guests = 2

[[sources]]
playlist = "https://www.youtube.com/playlist?list=PL2"
guests = 3
"""))
    assert manifest.segmentation.guests == 1
    assert [s.guests for s in manifest.sources] == [None, None, 2, 3]
    # A playlist's videos are known once listed; they carry their entry's guests.
    listed = [*manifest.sources[:3], Source("youtube", "https://www.youtube.com/watch?v="
                                            "bbbbbbbbbbb", "bbbbbbbbbbb", guests=3)]
    assert video_guests(manifest, listed) == {"aaaaaaaaaaa": 2, "bbbbbbbbbbb": 3}
    for bad, message in (("0", r"#1 guests=0.*from 1 to 4"), ('"2"', r"#1 guests='2'"),
                         ("true", r"#1 guests=True")):
        with pytest.raises(ConfigError, match=message):
            ShowManifest.load(write(tmp_path, BASE + f'[[sources]]\nyoutube = "dQw4w9WgXcQ"\n'
                                                     f"guests = {bad}\n"))
    with pytest.raises(ConfigError, match="exactly one of.*optionally `guests`"):
        ShowManifest.load(write(tmp_path, BASE + '[[sources]]\nguests = 2\n'))


def test_a_listed_channel_video_keeps_its_entrys_guests(monkeypatch) -> None:
    import yt_dlp

    from tasks.sources.listing import expand_source
    from tasks.sources.manifest import Filters, Source
    from tasks.sources.ytdlp import DownloadConfig

    class Listing:  # yt-dlp's flat listing of a channel, without the network
        def __init__(self, options) -> None:
            pass

        def __enter__(self):
            return self

        def __exit__(self, *exc) -> None:
            pass

        def extract_info(self, url, download=False, process=True):
            return {"entries": [{"id": "aaaaaaaaaaa"}, {"id": "bbbbbbbbbbb"}]}

    monkeypatch.setattr(yt_dlp, "YoutubeDL", Listing)
    channel = Source("channel", "https://www.youtube.com/@panel", guests=2)
    videos = expand_source(channel, Filters(), DownloadConfig())
    assert [(v.video_id, v.guests) for v in videos] == [("aaaaaaaaaaa", 2), ("bbbbbbbbbbb", 2)]
