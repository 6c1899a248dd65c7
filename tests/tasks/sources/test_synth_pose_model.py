"""The real pose model on a rendered episode: MediaPipe finds both people where the truth is.

Issue acceptance: exactly two people in >= 95% of frames and median wrist/elbow/shoulder 2D
error <= 0.2 shoulder widths. MediaPipe marks the shoulder/elbow surface a few pixels above the
joint centre the truth uses (docs/design.md); the error is checked raw, and the offset is reported.
"""

from __future__ import annotations

import av
import numpy as np
import pytest

from storage_schemas.core.skeleton import SKELETON
from tasks.gesture.keypoints import landmarks_to_keypoints
from tasks.pose.estimator import EstimatorConfig, open_estimator
from tasks.sources.synth_show import read_truth

pytestmark = pytest.mark.slow

ARM_JOINTS = ("left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist",
              "right_wrist")


def test_mediapipe_finds_both_people_on_their_ground_truth(rendered_episode) -> None:
    truth = read_truth(rendered_episode.folder).arrays["keypoints_2d"]  # (F, 2, 12, 2)
    size = np.array([640.0, 360.0])
    joints = [SKELETON.index(n) for n in ARM_JOINTS]
    left, right = SKELETON.index("left_shoulder"), SKELETON.index("right_shoulder")
    counts, errors, offsets = [], [], []
    with open_estimator(EstimatorConfig()) as estimator, \
            av.open(str(rendered_episode.video)) as container:
        for k, frame in enumerate(container.decode(video=0)):
            found = estimator.estimate(frame.to_ndarray(format="rgb24"), k * 40)
            counts.append(found.count)
            if found.count != 2:
                continue
            estimate, _ = landmarks_to_keypoints(found.landmarks, found.visibility)
            by_x = np.argsort(estimate[:, :, 0].mean(axis=1))  # host on the left
            for role in range(2):
                gt = truth[k, role] * size
                est = estimate[by_x[role]] * size
                shoulder_width = np.linalg.norm(gt[left] - gt[right])
                errors.append(np.linalg.norm(est[joints] - gt[joints], axis=1) / shoulder_width)
                offsets.append(est[joints] - gt[joints])
    counts = np.array(counts)
    assert len(counts) == 250
    assert np.mean(counts == 2) >= 0.95
    median = np.median(np.array(errors), axis=0)
    offset = np.median(np.array(offsets), axis=0)
    print("median error / shoulder width:", dict(zip(ARM_JOINTS, median.round(3), strict=True)))
    print("median offset (px, estimate - truth):",
          dict(zip(ARM_JOINTS, offset.round(1).tolist(), strict=True)))
    assert np.all(median <= 0.2), dict(zip(ARM_JOINTS, median, strict=True))
    # no swapped or shifted joints: what remains is MediaPipe's surface-vs-centre offset
    assert np.all(np.abs(offset) < 15.0)
