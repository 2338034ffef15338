"""The semantic stage of a run, off the SLAM loop's critical path (issue 15; EnvSLAM's keyframe-only
asynchronous segmentation):

- :mod:`~objectfusion.semantic_stage.frame_selection` chooses which frames go through it
  (keyframe criteria and the every-n cap);
- :mod:`~objectfusion.semantic_stage.render_snapshot` takes the map render at a selected frame's
  pose that a job carries, so the job never reads the live map;
- :mod:`~objectfusion.semantic_stage.worker` runs detection and the target-map update of one job
  at a time, inline or on a worker thread.

:class:`objectfusion.pipeline.ObjectFusionPipeline` drives the three.
"""
