"""The gesture-event detector's pieces: heat maps, peak picking, one-to-one matching."""

from __future__ import annotations

import numpy as np
import torch

from models.events import DetectorConfig, EventDetector, detect, heat_maps, match


def test_heat_maps_peak_at_each_event_of_its_kind():
    maps = heat_maps([[(0, 10), (1, 40)], []], n_frames=70, n_kinds=2, sigma=2.0)
    assert maps.shape == (2, 70, 2)
    assert maps[0, 10, 0] == 1.0 and maps[0, 40, 1] == 1.0
    assert int(maps[0, :, 0].argmax()) == 10 and maps[0, 40, 0] < 1e-6
    assert float(maps[1].max()) == 0.0


def test_detect_keeps_peaks_above_the_threshold_in_the_valid_frames_apart():
    p = np.zeros((70, 2))
    p[10, 0], p[12, 0], p[30, 0], p[65, 0] = 0.9, 0.8, 0.3, 0.95  # 12 too close to 10
    p[20, 1] = 0.6
    p[11, 0] = 0.85  # a shoulder of the peak at 10, not a peak
    found = detect(p, n_valid=60, threshold=0.5, min_gap=5)
    assert found == [(0, 10), (1, 20)]  # 30 below threshold, 65 in the padding


def test_match_pairs_one_to_one_within_the_tolerance_and_only_the_same_kind():
    true = [(0, 10), (0, 30), (1, 50)]
    found = [(0, 12), (0, 13), (1, 20), (0, 45)]
    counts = match(true, found, n_kinds=2, tolerance=10)
    assert counts.true.tolist() == [2, 1] and counts.found.tolist() == [3, 1]
    # (0,10)-(0,12) paired; (0,13) is left over (one-to-one); 30 vs 45 is 15 frames: too far;
    # the kind-1 detection at 20 is 30 frames from its event
    assert counts.paired.tolist() == [1, 0]
    assert counts.error_frames.tolist() == [2.0, 0.0]


def test_detector_maps_frames_to_per_frame_logits():
    torch.manual_seed(0)
    model = EventDetector(DetectorConfig(frame_dim=36, n_kinds=3, channels=8))
    out = model(torch.randn(4, 70, 36))
    assert out.shape == (4, 70, 3)
    # a change at frame 60 cannot move frame 0's output (receptive field 61 frames, centred)
    frames = torch.randn(1, 70, 36)
    moved = frames.clone()
    moved[0, 60:] += 5.0
    assert torch.allclose(model(frames)[0, 0], model(moved)[0, 0])
