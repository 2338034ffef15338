"""How torch's OpenMP worker threads wait between kernels (issue 15).

A SLAM step is hundreds of small torch kernels. Between two of them libgomp's threads either spin
(``OMP_WAIT_POLICY=ACTIVE``: the next kernel starts at once) or sleep on a futex (``PASSIVE``:
the core is free for others, but every kernel pays a wake-up). Neither suits a run: with the
detector's thread beside the SLAM loop on few cores, spinning threads hold the cores the
detector needs, and without it sleeping costs the SLAM step its wake-ups. libgomp's
``GOMP_SPINCOUNT`` gives the middle way: spin that many iterations (a few to a few hundred
microseconds, enough to bridge the gap between two kernels of one step), then sleep (so a thread
idle for longer, e.g. while the loop waits on Python work or the detector runs, gives its core
back). The default count and the measurements that chose it are in ``DEFAULT_SPINCOUNT``.

libgomp reads the variables once, when torch loads its OpenMP runtime, so this must run before
anything imports torch: ``import surfels`` calls it (and ``import objectfusion`` imports surfels first). A setting of the
user (either variable) is kept.
"""

from __future__ import annotations

import os

DEFAULT_SPINCOUNT = "10000"
"""libgomp busy-wait iterations before a waiting thread sleeps (chosen by bench/bench_run.py with --omp,
figures in README.md "Threads and waiting")."""


def bound_openmp_spinning(environ=os.environ) -> None:
    """Set ``GOMP_SPINCOUNT`` to :data:`DEFAULT_SPINCOUNT` unless the user set ``OMP_WAIT_POLICY``
    or ``GOMP_SPINCOUNT`` (with neither set, libgomp spins 300,000 iterations, ~1 ms; with
    ``OMP_WAIT_POLICY`` set it spins 0 or without bound)."""
    if "OMP_WAIT_POLICY" not in environ and "GOMP_SPINCOUNT" not in environ:
        environ["GOMP_SPINCOUNT"] = DEFAULT_SPINCOUNT
