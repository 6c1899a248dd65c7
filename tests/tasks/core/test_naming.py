"""Run names carry the show, the video and the model (tasks/core/naming.py)."""

from __future__ import annotations

from pathlib import Path

from tasks.core.naming import manifest_show, run_label
from tasks.sources.manifest import Source
from tasks.sources.synth_show import SynthShowConfig


class _Trained:
    show, kind, method, learning_target = "synth", "speaking", "vector", "both"


def test_labels_come_from_parameters_or_their_attributes() -> None:
    assert run_label({"show": "tiny", "video_id": "v1", "settings": object()}) == "tiny/v1"
    # download(show, source): the video id is the source's; its `kind` is no model kind
    assert run_label({"show": "tiny", "source": Source("youtube", "abc", "abc")}) == "tiny/abc"
    assert run_label({"config": SynthShowConfig(show="tiny", n_episodes=1)}) == "tiny"
    assert run_label({"show": "s", "kind": "listening", "method": "global",
                      "learning_target": "host"}) == "s/listening/global/host"
    assert run_label({"settings": object(), "trained": _Trained()}) == \
        "synth/speaking/vector/both"
    assert run_label({"settings": object()}) == ""


def test_manifest_show_reads_the_declared_name(tmp_path: Path) -> None:
    manifest = tmp_path / "file-name.toml"
    manifest.write_text('[show]\nname = "declared"\n')
    assert manifest_show(manifest) == "declared"
    assert manifest_show(tmp_path / "missing.toml") == "missing"
