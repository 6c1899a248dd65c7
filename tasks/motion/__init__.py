"""Motion synthesis (paper VI-A): generated keypoints -> avatar video and Pepper joint timeline."""
