# ICL-NUIM living room / office sequences in TUM layout (synthetic, fy = -480 calibration preset).
dataset:
  # ICL-NUIM renders depth up to the far wall; beyond 4 m its noise model is unrealistic.
  depth_max: 4.0
detection:
  detector: nanodet
targets:
  output_score_threshold: 0.35
