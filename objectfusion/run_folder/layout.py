"""The run folder's layout: the files ``objectfusion run`` writes and ``view``/``export``/``eval``
read, in one place (the run-folder contract).

Layout (every file optional except where a reader needs it)::

    DIR/trajectory.txt       TUM trajectory, T_wc per processed frame (metres, OpenCV camera axes)
    DIR/map.surfels          the surfel map (surfels.map_io); semantic channels when labelled:
                             "semantic_class" (N,) int32 COCO-80 id, -1 = none;
                             "semantic_instance" (N,) int32 object id, 0 = none
    DIR/summary.json         {"frames": N, "fps": ..., ...}
    DIR/config.yaml          the full configuration the run used
    DIR/detections.jsonl     one JSON line per processed frame: {"frame", "timestamp", "raw": [...], "fused": [...]}
    DIR/objects.json         {"objects": [{"id", "class_name", "class_id", "score", "n_surfels", "center",
                              "aabb_min", "aabb_max", "obb": {"center", "extent", "rotation"}}]}
    DIR/segmentation/<strategy>/000123.png           uint8 class mask (class_id + 1, 0 = background)
    DIR/segmentation/<strategy>/000123_color.png     colour preview
    DIR/segmentation/<strategy>/instance/000123.png  uint16 target id
    DIR/thumbnails/000123.jpg                        small RGB thumbnails of the processed frames
    DIR/checkpoints/000250/                          run state after 250 frames, for --resume
                                                     (objectfusion.run.checkpoint; the newest two kept)

summary.json's "status" says how the run ended: "running" (still going, or killed), "complete",
"interrupted" (SIGINT/SIGTERM; "reason" says which) or "failed" ("reason" says why); "last_frame"
is the index of the last frame done. Only the files named here belong to a run: ``--overwrite``
removes these and nothing else.
"""

SEMANTIC_CLASS_CHANNEL = "semantic_class"
"""Map channel: (N,) int32 COCO-80 class id per surfel, -1 = none / background."""
SEMANTIC_INSTANCE_CHANNEL = "semantic_instance"
"""Map channel: (N,) int32 object (target) id per surfel, 0 = none."""

MAP_FILE = "map.surfels"
TRAJECTORY_FILE = "trajectory.txt"
SUMMARY_FILE = "summary.json"
CONFIG_FILE = "config.yaml"
DETECTIONS_FILE = "detections.jsonl"
OBJECTS_FILE = "objects.json"
SEGMENTATION_DIR = "segmentation"
THUMBNAILS_DIR = "thumbnails"
CHECKPOINT_DIR = "checkpoints"

RUN_FILES = (MAP_FILE, TRAJECTORY_FILE, SUMMARY_FILE, CONFIG_FILE, DETECTIONS_FILE, OBJECTS_FILE)
"""The single files a run writes (besides the folders SEGMENTATION_DIR, THUMBNAILS_DIR, CHECKPOINT_DIR)."""
RUN_MARKERS = (SUMMARY_FILE, CONFIG_FILE, TRAJECTORY_FILE, MAP_FILE, CHECKPOINT_DIR)
"""Any of these in a folder means it holds a run."""
