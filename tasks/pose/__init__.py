"""Pose stage: offline model bundle, estimator, tracking, filters and the `estimate_poses` task."""
