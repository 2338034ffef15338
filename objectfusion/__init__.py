"""ObjectFusion: object detection and segmentation fused with dense RGB-D surfel SLAM."""

__version__ = "0.1.0"
