"""Mono float samples -> AAC packets in an open PyAV container (the avatar's and the Synth
Show's soundtracks)."""

from __future__ import annotations

from fractions import Fraction
from typing import Any

import numpy as np

AAC_FRAME = 1024  # samples per AAC frame


def mux_mono_aac(container: Any, stream: Any, samples: np.ndarray, sample_rate: int) -> None:
    """Encode `samples` (float, mono) through the AAC `stream` of `container`, then flush it."""
    import av

    samples = np.asarray(samples, np.float32)
    for start in range(0, len(samples), AAC_FRAME):
        block = av.AudioFrame.from_ndarray(samples[None, start:start + AAC_FRAME],
                                           format="fltp", layout="mono")
        block.sample_rate = sample_rate
        block.pts = start
        block.time_base = Fraction(1, sample_rate)
        for packet in stream.encode(block):
            container.mux(packet)
    for packet in stream.encode():
        container.mux(packet)
