# Scenes written by `objectfusion synth`: the simulated detector reads their ground-truth boxes.
detection:
  detector: simulated
