# TUM RGB-D sequences (Kinect v1, 30 Hz) with the bundled NanoDet detector.
detection:
  detector: nanodet
targets:
  # NanoDet's scores on TUM frames sit at 0.35-0.6: report fused targets from its own threshold.
  output_score_threshold: 0.35
