"""How torch's OpenMP worker threads wait between kernels (issue 15).

A SLAM step is hundreds of small torch kernels. Between two of them libgomp's threads either spin
(``OMP_WAIT_POLICY=ACTIVE``: the next kernel starts at once) or sleep on a futex (``PASSIVE``:
the core is free for others, but every kernel pays a wake-up). Neither suits a run: with the
detector's thread beside the SLAM loop on few cores, spinning threads hold the cores the
detector needs, and without it sleeping costs the SLAM step its wake-ups. libgomp's
``GOMP_SPINCOUNT`` gives the middle way: spin that many iterations (each a pause instruction or
so: 100 spins are a few microseconds, about the gap between two kernels of one step), then sleep
(so a thread idle for longer, e.g. while the loop runs Python code or the detector runs, gives its
core back). The default count and the measurements that chose it are at ``DEFAULT_SPINCOUNT``.

libgomp reads the variables once, when torch loads its OpenMP runtime, so this must run before
anything imports torch: ``import surfels`` calls it (and ``import objectfusion`` imports surfels first). A setting of the
user (either variable) is kept.
"""

from __future__ import annotations

import os

DEFAULT_SPINCOUNT = "100"
"""libgomp busy-wait iterations before a waiting thread sleeps.

Measured with ``objectfusion.run.run`` on the TUM sample (one run per setting in turn, 50-100
frames, 2-core shared machine under heavy load, load average 13-15): ``--detector none`` 3.81
frames/s at 100 spins against 2.33 and 3.99 for two PASSIVE runs around it, with the same CPU time
(6.6 s vs 6.8-6.9 s for 50 frames); 1000 spins 3.12 frames/s and 25 % more CPU time (8.5 s);
10,000 spins 0.46 frames/s against 2.42 PASSIVE (100 frames, 60 s of CPU against 15 s: a spinning
thread keeps its core while the thread it waits for is descheduled). With NanoDet, 100 spins and
PASSIVE were within the noise (2.74 vs 1.96 frames/s, 13.3 vs 11.5 s CPU). So on a loaded machine
anything beyond ~100 spins is harmful; 100 is the longest tried that costs nothing there. On a
quiet machine of your own, ``OMP_WAIT_POLICY=ACTIVE`` is faster for ``--detector none`` (README).
Re-measure with ``GOMP_SPINCOUNT=N .venv/bin/python bench/bench_run.py`` (the variable reaches every
method), or in one run with ``--methods engine,engine@GOMP_SPINCOUNT=1000,...``. Such a run (100
TUM frames, two rounds, load average 20-25): 100 spins 2.53 / 1.07 frames/s, 1000 spins 2.17 /
1.03, 10,000 spins 0.63 / 0.42, one torch thread 2.11 / 1.72, Open3D (TBB, which this variable does
not reach) 0.88 / 0.48; ``OMP_WAIT_POLICY=ACTIVE`` 0.09 frames/s (5 frames, load average 16).

Longer spinning is what made the engine 2.1-2.35x Open3D in the third session: that benchmark
imported torch before surfels, so it ran under libgomp's default spinning (300,000 spins). The
engine's own work has grown little since: ``bench/bench_slam_stages.py --cpu`` (one thread, thread
CPU time) gives 163-164 ms per frame at that commit (18b4aed) and 171-175 ms now, both measured
under load."""


def bound_openmp_spinning(environ=os.environ) -> None:
    """Set ``GOMP_SPINCOUNT`` to :data:`DEFAULT_SPINCOUNT` unless the user set ``OMP_WAIT_POLICY``
    or ``GOMP_SPINCOUNT`` (with neither set, libgomp spins 300,000 iterations, ~1 ms; with
    ``OMP_WAIT_POLICY`` set it spins 0 or without bound)."""
    if "OMP_WAIT_POLICY" not in environ and "GOMP_SPINCOUNT" not in environ:
        environ["GOMP_SPINCOUNT"] = DEFAULT_SPINCOUNT
