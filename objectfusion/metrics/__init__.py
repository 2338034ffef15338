"""Evaluation metrics: trajectory, detection (eq. 19-21) and segmentation (eq. 22-27)."""
