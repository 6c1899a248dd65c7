"""The optional ASR backend: off by default, clear errors when asked for but unavailable."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from storage_schemas.core.errors import ConfigError
from tasks.audio.asr import AsrConfig, FasterWhisperBackend, load_backend


def test_off_by_default() -> None:
    assert load_backend(AsrConfig()) is None


def test_config_errors() -> None:
    with pytest.raises(ConfigError, match="unknown"):
        AsrConfig(backend="vosk")
    with pytest.raises(ConfigError, match="model_dir"):
        AsrConfig(backend="faster-whisper")


@pytest.mark.skipif(importlib.util.find_spec("faster_whisper") is not None,
                    reason="faster-whisper is installed here")
def test_missing_package_says_how_to_install(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="pip install faster-whisper"):
        FasterWhisperBackend(tmp_path)


@pytest.mark.skipif(importlib.util.find_spec("faster_whisper") is None,
                    reason="faster-whisper is not installed (optional)")
def test_missing_model_folder(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="model.bin"):
        FasterWhisperBackend(tmp_path)
