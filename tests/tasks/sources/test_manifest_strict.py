"""Manifest mistakes are caught when the manifest loads, naming file and field (README
"Reliability", manifest attacks).

Before: a binary manifest gave a bare UnicodeDecodeError, a folder IsADirectoryError;
`min_clip_s = "one"` a `'<' not supported` TypeError, `windows_s = "abc"` a bare ValueError,
`min_clip_s = true` was taken as 1.0 and `end_s = inf` accepted; a missing enrollment file, an
unknown enrollment video or `generated = true` without a Synth Show loaded fine and failed only
after every download and decode; show names of 89-128 characters failed at training.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from storage_schemas import io, layout
from storage_schemas.core.errors import ConfigError, InvalidIdError
from storage_schemas.core.settings import Settings
from tasks.sources.manifest import ShowManifest
from tasks.sources.synth_show import SynthShowConfig
from tests.helpers import REPO_ROOT

YOUTUBE = '[[sources]]\nyoutube = "dQw4w9WgXcQ"\n'


def manifest(name: str = "demo", enrollment: str = 'video = "dQw4w9WgXcQ"\nstart_s = 1.0\n'
             'end_s = 5.0', sections: str = "", sources: str = YOUTUBE) -> str:
    return (f'[show]\nname = "{name}"\nhost = "H"\nhost_side = "left"\n'
            f"[host_enrollment]\n{enrollment}\n{sections}\n{sources}")


def load(tmp_path: Path, text: str | bytes) -> ShowManifest:
    path = tmp_path / "demo.toml"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return ShowManifest.load(path)


def test_a_valid_manifest_loads(tmp_path: Path) -> None:
    assert load(tmp_path, manifest()).enrollment.end_s == 5.0


def test_binary_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"demo.toml: not a text file .*UTF-8 TOML"):
        load(tmp_path, b"\x89PNG\r\n\x1a\n\x00\xff\xfe binary")


def test_folder(tmp_path: Path) -> None:
    (tmp_path / "show.toml").mkdir()
    with pytest.raises(ConfigError, match=r"show.toml is a folder, not a file"):
        ShowManifest.load(tmp_path / "show.toml")


@pytest.mark.parametrize(("sections", "message"), [
    ('[segmentation]\nmin_clip_s = "one"',
     r"\[segmentation\] min_clip_s='one': must be a number, e.g. min_clip_s = 1.0"),
    ('[segmentation]\nwindows_s = "abc"',
     r"\[segmentation\] windows_s='abc': must be a list of numbers, e.g. windows_s = \[1.0, 1.6\]"),
    ('[segmentation]\nwindows_s = [1.0, "x"]', r"\[segmentation\] windows_s\[1\]='x'"),
    ("[segmentation]\nmin_clip_s = true", r"\[segmentation\] min_clip_s=True: must be a number"),
    ("[segmentation]\nmax_cluster_windows = 2.5",
     r"max_cluster_windows=2.5: must be a whole number"),
    ("[segmentation]\nmax_clip_s = inf", r"max_clip_s=inf: .*finite"),
    ("[segmentation]\nhop_s = nan", r"hop_s=nan: .*finite"),
    ("[filters]\nmax_videos = true", r"\[filters\] max_videos=True: must be a whole number"),
    ("[filters]\nmin_duration_s = false", r"\[filters\] min_duration_s=False"),
    ('[filters]\nmax_duration_s = "long"', r"\[filters\] max_duration_s='long'"),
])
def test_values_of_the_wrong_type(tmp_path: Path, sections: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as caught:
        load(tmp_path, manifest(sections=sections))
    assert "demo.toml" in str(caught.value)


@pytest.mark.parametrize(("enrollment", "message"), [
    ('video = "dQw4w9WgXcQ"\nstart_s = 1.0\nend_s = inf', r"end_s=inf: .*finite"),
    ('video = "dQw4w9WgXcQ"\nstart_s = true\nend_s = 5.0', r"start_s=True: must be a number"),
    ('video = "dQw4w9WgXcQ"\nstart_s = "0"\nend_s = 5.0', r"start_s='0'"),
    ('file = "missing.wav"', r"\[host_enrollment\] file: .*missing.wav does not exist"),
    ('video = "aaaaaaaaaaa"\nstart_s = 0.0\nend_s = 4.0',
     r"\[host_enrollment\] video: 'aaaaaaaaaaa' is not one of the show's videos "
     r"\('dQw4w9WgXcQ'\)"),
    ("generated = true", r"\[host_enrollment\] generated: .*no `synth` source"),
    ("generated = 1", r"\[host_enrollment\] generated: must be true or false"),
])
def test_enrollment_is_checked_at_load(tmp_path: Path, enrollment: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as caught:
        load(tmp_path, manifest(enrollment=enrollment))
    assert "demo.toml" in str(caught.value)


def test_generated_enrollment_with_other_sources(tmp_path: Path) -> None:
    sources = '[[sources]]\nsynth = { episodes = 1 }\n' + YOUTUBE
    with pytest.raises(ConfigError, match=r"only Synth Show episodes carry a generated"):
        load(tmp_path, manifest(enrollment="generated = true", sources=sources))
    assert load(tmp_path, manifest(enrollment="generated = true",
                                   sources='[[sources]]\nsynth = { episodes = 1 }\n'))


def test_enrollment_video_of_a_channel_is_checked_once_listed(tmp_path: Path) -> None:
    """A channel's ids are unknown at load time: the build checks after listing."""
    sources = '[[sources]]\nchannel = "https://www.youtube.com/@x"\n'
    shown = load(tmp_path, manifest(enrollment='video = "aaaaaaaaaaa"\nstart_s = 0.0\n'
                                               'end_s = 4.0', sources=sources))
    from tasks.sources.manifest import Source, check_enrollment_video

    listed = [Source("youtube", "https://www.youtube.com/watch?v=bbbbbbbbbbb", "bbbbbbbbbbb")]
    with pytest.raises(ConfigError, match="'aaaaaaaaaaa' is not one of the show's videos"):
        check_enrollment_video(shown.enrollment, listed, "demo.toml [host_enrollment]")


def test_show_name_length_is_the_same_everywhere(tmp_path: Path, settings: Settings) -> None:
    longest = "s" * layout.SHOW_NAME_MAX
    assert load(tmp_path, manifest(name=longest)).name == longest
    with pytest.raises(ConfigError, match=rf"\[show\] name: .*at most {layout.SHOW_NAME_MAX}"):
        load(tmp_path, manifest(name=longest + "s"))
    with pytest.raises(ConfigError, match=f"at most {layout.SHOW_NAME_MAX}"):
        SynthShowConfig(show=longest + "s")
    with pytest.raises(InvalidIdError, match=f"at most {layout.SHOW_NAME_MAX}"):
        io.write_partition("videos", [], settings, show=longest + "s")
    # The longest id built from the longest show name still is a valid id: a checkpoint.
    from storage_schemas.core import vocab

    folder = "-".join([longest, max(vocab.KINDS, key=len), max(vocab.METHODS, key=len),
                       max(vocab.LEARNING_TARGETS, key=len), "f" * layout.RUN_KEY_CHARS])
    assert len(folder) == layout.ID_MAX
    layout.checkpoints_dir(settings, folder)


def test_build_stops_on_a_bad_manifest_before_starting_anything(tmp_path: Path) -> None:
    """The real CLI: one line naming the file, exit 1, no traceback, no Prefect start-up."""
    (tmp_path / "folder.toml").mkdir()
    (tmp_path / "binary.toml").write_bytes(b"\x00\xff\xfe\x00")
    (tmp_path / "typed.toml").write_text(manifest(sections='[segmentation]\nmin_clip_s = "one"'))
    for name, message in [("folder.toml", "is a folder"), ("binary.toml", "not a text file"),
                          ("typed.toml", "min_clip_s='one': must be a number")]:
        done = subprocess.run([sys.executable, "-m", "flows.cli", "build", str(tmp_path / name)],
                              cwd=REPO_ROOT, capture_output=True, text=True, timeout=300,
                              env={**os.environ, "GESTUREBOT_DATA": str(tmp_path / "data")})
        assert done.returncode == 1, done.stderr[-2000:]
        assert message in done.stderr and name in done.stderr
        assert "Traceback" not in done.stderr
        assert not (tmp_path / "data").exists()


SHOW = '[show]\nname = "demo"\nhost = "H"\nhost_side = "left"\n'
FILE_ENROLLMENT = '[host_enrollment]\nfile = "host.wav"\n'
SYNTH_ENROLLMENT = "[host_enrollment]\ngenerated = true\n"


@pytest.mark.parametrize(("text", "field", "instead"), [
    # (manifest, the field the message names, what it says to write instead)
    (FILE_ENROLLMENT + YOUTUBE, "missing table [show]", '[show] name = "myshow"'),
    ('[show]\nhost = "H"\nhost_side = "left"\n' + FILE_ENROLLMENT + YOUTUBE,
     "[show] name", 'name = "myshow"'),
    ('[show]\nname = 3\nhost = "H"\nhost_side = "left"\n' + FILE_ENROLLMENT + YOUTUBE,
     "[show] name", "3 is not text"),
    ('[show]\nname = "demo"\ntitle = 5\nhost = "H"\nhost_side = "left"\n' + FILE_ENROLLMENT
     + YOUTUBE, "[show] title", 'title = "My Show"'),
    ('[show]\nname = "a/b"\nhost = "H"\nhost_side = "left"\n' + FILE_ENROLLMENT + YOUTUBE,
     "[show] name", f"only (no '/', '..', spaces or control characters), at most "
                    f"{layout.SHOW_NAME_MAX} characters"),
    (SHOW + YOUTUBE, "missing table [host_enrollment]", 'file = "host.wav"'),
    (SHOW + '[host_enrollment]\nvideo = "dQw4w9WgXcQ"\n' + YOUTUBE, "[host_enrollment]",
     "start_s = 12.0, end_s = 22.0"),
    (SHOW + FILE_ENROLLMENT + "[[sources]]\nfiles = 3\n", "[[sources]] #1 files",
     'files = "videos/*.mp4"'),
    (SHOW + FILE_ENROLLMENT + '[[sources]]\nurl = "ftp://host/a.mp4"\n', "[[sources]] #1 url",
     'url = "https://'),
    (SHOW + SYNTH_ENROLLMENT + '[[sources]]\nsynth = { episodes = "x" }\n',
     "[[sources]] #1 synth n_episodes='x'", "e.g. n_episodes = 3"),
    (SHOW + SYNTH_ENROLLMENT + "[[sources]]\nsynth = { epsiodes = 2 }\n",
     "[[sources]] #1 synth: unknown settings ['epsiodes']", "known: "),
    (SHOW + SYNTH_ENROLLMENT + '[[sources]]\nsynth = { show = "other" }\n',
     "[[sources]] #1 synth show", "comes from [show] name; remove it"),
    (SHOW + FILE_ENROLLMENT + YOUTUBE + '[filters]\ndate_after = "yesterday"\n',
     "[filters] date_after='yesterday'", "YYYY-MM-DD"),
    (SHOW + FILE_ENROLLMENT + YOUTUBE + "[filters]\nmin_duration_s = 10\nmax_duration_s = 5\n",
     "[filters]: min_duration_s=10.0", "swap them"),
    (SHOW + FILE_ENROLLMENT + YOUTUBE + "[filters]\nmax_videos = 0\n", "[filters]: max_videos=0",
     "max_videos = 20"),
])
def test_every_manifest_error_names_file_and_field_and_what_to_write(
        tmp_path: Path, text: str, field: str, instead: str) -> None:
    (tmp_path / "host.wav").write_bytes(b"RIFF")
    with pytest.raises(ConfigError) as caught:
        load(tmp_path, text)
    message = str(caught.value)
    assert message.startswith(str(tmp_path / "demo.toml")), message
    assert field in message and instead in message, message
    assert message.count("demo.toml") == 1, message  # one prefix, not one per level


def test_synth_options_that_load_are_the_ones_the_build_uses(tmp_path: Path) -> None:
    from tasks.sources.plan import synth_config

    loaded = load(tmp_path, SHOW + SYNTH_ENROLLMENT
                  + "[[sources]]\nsynth = { episodes = 2, seed = 3, min_duration_s = 10.0 }\n")
    (source,) = loaded.sources
    config = synth_config(loaded.name, source.options)
    assert (config.n_episodes, config.seed, config.min_duration_s) == (2, 3, 10.0)
