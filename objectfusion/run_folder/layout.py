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
