"""ObjectFusion: object detection and segmentation fused with dense RGB-D surfel SLAM."""

import os as _os

# torch's OpenMP threads busy-wait between kernels by default. The SLAM step is hundreds of small
# kernels, and when the cores are shared (the reader, writer and detection threads of a run, or
# other processes) a spinning thread holds a core that the thread it waits for needs: on the
# loaded 2-core test machine a frame took > 6 s with 2 torch threads against 0.11-0.18 s with
# passive waiting (bench/bench_run.py notes). OpenMP reads this once, when torch loads, so it is
# set here, before anything imports torch; a value the user set is kept.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
