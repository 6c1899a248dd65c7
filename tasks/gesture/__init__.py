"""Gesture representation (paper IV-C to IV-E): 12 keypoints, rotation, normalisation, packing."""
