"""The dataset report: one HTML page per show with pictures of what the build kept and why."""
