"""Reader and writer threads of a run: frames in order, reader errors at the right frame, writes
in order, write errors surfaced on the loop's thread; background threads below the loop's priority."""

from __future__ import annotations

import os
import sys
import threading

import numpy as np
import pytest

from detection.job_thread import JobThread

from surfels.camera import Intrinsics

from objectfusion.datasets import Dataset, DatasetConfig, DatasetError, FrameSource
from objectfusion.run.frame_prefetch import FramePrefetcher
from objectfusion.run.image_writer_thread import BackgroundWriter
from objectfusion.thread_priority import lower_current_thread_priority, priority_lowering

K = Intrinsics(8, 6, 10.0, 10.0, 3.5, 2.5)


def _dataset(n: int, bad: set[int] = frozenset(), on_bad_frame: str = "error") -> Dataset:
    """n tiny frames whose colour and depth encode the source index; sources in ``bad`` fail."""

    def load(src: FrameSource):
        if src.key in bad:
            raise DatasetError(f"frame-{src.key}.png: cannot decode colour image")
        return (np.full((6, 8, 3), src.key, np.uint8), np.full((6, 8), 0.5 + src.key, np.float32), {})

    sources = [FrameSource(timestamp=0.1 * i, key=i) for i in range(n)]
    return Dataset("plain", "mem", K, 1000.0, sources, load, DatasetConfig(on_bad_frame=on_bad_frame))


@pytest.mark.parametrize("depth", [0, 1, 3])
def test_prefetch_delivers_every_frame_in_order(depth):
    with FramePrefetcher(_dataset(25), depth) as frames:
        got = [(f.index, int(f.color[0, 0, 0]), float(f.depth[0, 0])) for f in frames]
    assert got == [(i, i, 0.5 + i) for i in range(25)]


@pytest.mark.parametrize("depth", [0, 2])
def test_prefetch_raises_the_reader_error_at_the_bad_frame(depth):
    seen = []
    with pytest.raises(DatasetError, match="frame-7.png"):
        with FramePrefetcher(_dataset(20, bad={7}), depth) as frames:
            for f in frames:
                seen.append(f.index)
    assert seen == list(range(7))


def test_prefetch_skips_a_bad_frame_when_configured():
    ds = _dataset(10, bad={3}, on_bad_frame="skip")
    with FramePrefetcher(ds, 2) as frames:
        got = [int(f.color[0, 0, 0]) for f in frames]
    assert got == [0, 1, 2, 4, 5, 6, 7, 8, 9]
    assert [i for i, _ in ds.skipped] == [3]


def test_prefetch_stops_its_reader_when_the_loop_stops_early():
    p = FramePrefetcher(_dataset(50), 2)
    it = iter(p)
    assert next(it).index == 0
    p.close()
    assert p._thread is None
    assert len(p.read_ms) <= 4  # one taken + at most 2 queued + 1 being read when stopped


@pytest.mark.parametrize("depth", [0, 2])
def test_writer_runs_writes_in_order_and_finishes_on_close(depth):
    done = []
    with BackgroundWriter(lambda i, s: done.append((i, s)), depth) as w:
        for i in range(30):
            w.submit(i, str(i))
    assert done == [(i, str(i)) for i in range(30)]
    assert len(w.write_ms) == 30


def test_writer_error_is_raised_on_the_loop_thread():
    def write(i):
        if i == 3:
            raise OSError("disk full")

    w = BackgroundWriter(write, 2)
    with pytest.raises(OSError, match="disk full"):
        for i in range(200):
            w.submit(i)
        w.close()


# ---------------------------------------------------------------------------------------------
# Background threads below the loop's priority (runtime.background_nice)

linux_nice = pytest.mark.skipif(not (hasattr(os, "setpriority") and hasattr(threading, "get_native_id")
                                     and sys.platform.startswith("linux")), reason="per-thread nice values are Linux's")


def _nice_of_current_thread() -> int:
    return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())


@linux_nice
def test_lowering_a_thread_priority_changes_that_thread_only():
    base = os.getpriority(os.PRIO_PROCESS, 0)
    seen = []
    t = threading.Thread(target=lambda: seen.append((lower_current_thread_priority(3), _nice_of_current_thread())))
    t.start()
    t.join()
    assert seen == [(min(19, base + 3), min(19, base + 3))]
    assert os.getpriority(os.PRIO_PROCESS, 0) == base  # the calling (loop) thread keeps its priority
    assert priority_lowering(0) is None


@linux_nice
def test_reader_writer_and_job_threads_run_their_start_hook_on_their_own_thread():
    main = threading.get_native_id()
    seen = {}

    def hook(name):
        return lambda: seen.setdefault(name, (threading.get_native_id(), lower_current_thread_priority(2),
                                              _nice_of_current_thread()))

    base = os.getpriority(os.PRIO_PROCESS, 0)
    with FramePrefetcher(_dataset(3), 2, hook("reader")) as frames:
        assert [f.index for f in frames] == [0, 1, 2]
    w = BackgroundWriter(lambda x: None, 2, hook("writer"))
    w.submit(1)
    w.close()
    jobs = JobThread(lambda job: (job, _nice_of_current_thread()), "test-worker", on_start=hook("worker"))
    assert jobs.submit(5) and jobs.wait_idle(10)
    results, error = jobs.take()
    jobs.close()
    assert error is None and results == [(5, min(19, base + 2))]
    inline = JobThread(lambda job: job, "inline", inline=True, on_start=hook("inline"))
    assert inline.submit(1) and inline.take() == ([1], None)
    assert set(seen) == {"reader", "writer", "worker"}  # inline runs no thread, so no hook
    for tid, after, now in seen.values():
        assert tid != main and after == now == min(19, base + 2)
    assert os.getpriority(os.PRIO_PROCESS, 0) == base


def test_background_nice_is_validated():
    from objectfusion.config.schema import RuntimeConfig

    assert (RuntimeConfig().background_nice, RuntimeConfig().semantic_nice) == (5, 0)
    with pytest.raises(ValueError, match="background_nice"):
        RuntimeConfig(background_nice=20)
    with pytest.raises(ValueError, match="semantic_nice"):
        RuntimeConfig(semantic_nice=-1)
