"""ObjectFusion: object detection and segmentation fused with dense RGB-D surfel SLAM."""

# How torch's OpenMP threads wait between kernels (surfels/omp_wait.py): libgomp reads it once, when
# torch loads, so importing surfels first sets it before anything here imports torch.
import surfels as _surfels  # noqa: F401

__version__ = "0.1.0"
