"""DetectionScheduler: every-N selection, asynchronous tagging, bounded in-flight work, class filter."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from detection import (ClassFilter, Detection, DetectionConfig, DetectionScheduler, create_scheduler,
                       write_jsonl)


def frame(i: int) -> np.ndarray:
    """A 4x4 image whose first pixel stores the frame index (so a detector can tell frames apart)."""
    rgb = np.zeros((4, 4, 3), np.uint8)
    rgb[0, 0, 0] = i
    return rgb


class PixelDetector:
    """Reports the frame it saw (from the pixel) as the box's x_left; a cup and a person."""

    name = "pixel"
    classes = ("cup", "person")

    def __init__(self, gate: threading.Event | None = None):
        self.gate = gate
        self.calls = []
        self.started = threading.Event()

    def detect(self, rgb, frame_index=None, timestamp=None):
        self.started.set()
        if self.gate is not None:
            assert self.gate.wait(10), "test gate never opened"
        seen = int(rgb[0, 0, 0])
        self.calls.append((seen, frame_index, timestamp))
        return [Detection(float(seen), 0, 1, 1, "cup", 41, 0.9), Detection(float(seen), 0, 1, 1, "person", 0, 0.8)]


def test_every_n_selection_synchronous():
    det = PixelDetector()
    sched = DetectionScheduler(det, every_n=4)
    accepted = [sched.submit(i, i * 0.1, frame(i)) for i in range(11)]
    assert accepted == [i % 4 == 0 for i in range(11)]
    batches = sched.poll()
    assert [b.frame_index for b in batches] == [0, 4, 8]
    assert [b.timestamp for b in batches] == pytest.approx([0.0, 0.4, 0.8])
    assert det.calls == [(0, 0, 0.0), (4, 4, pytest.approx(0.4)), (8, 8, pytest.approx(0.8))]
    assert all(d.frame_index == b.frame_index for b in batches for d in b.detections)
    assert sched.poll() == []
    assert (sched.submitted, sched.selected, sched.run, sched.dropped_busy) == (11, 3, 3, 0)


def test_asynchronous_results_are_tagged_with_their_frame():
    det = PixelDetector()
    with DetectionScheduler(det, every_n=1, asynchronous=True) as sched:
        batches = []
        buffer = frame(0)
        for i in range(30):
            buffer[0, 0, 0] = i  # the caller reuses its buffer: the scheduler must have copied it
            sched.submit(i, 10.0 + i, buffer)
            batches += sched.poll()
        batches += sched.drain(timeout=10)
    assert batches, "no batch came back"
    assert len(batches) == sched.run and sched.run + sched.dropped_busy == 30
    for b in batches:
        assert b.timestamp == 10.0 + b.frame_index and b.ms >= 0
        assert all(d.x_left == b.frame_index and d.frame_index == b.frame_index for d in b.detections)
    assert [b.frame_index for b in batches] == sorted(b.frame_index for b in batches)


def test_busy_worker_drops_new_frames_instead_of_queueing():
    gate = threading.Event()
    det = PixelDetector(gate)
    sched = DetectionScheduler(det, every_n=2, asynchronous=True)
    assert sched.submit(0, 0.0, frame(0))
    assert det.started.wait(10) and sched.busy
    # frames 1, 3 are not selected; 2, 4, 6 are selected but the worker is busy with frame 0
    assert [sched.submit(i, float(i), frame(i)) for i in range(1, 7)] == [False] * 6
    assert sched.dropped_busy == 3 and sched.poll() == []
    gate.set()
    assert [b.frame_index for b in sched.drain(timeout=10)] == [0]
    assert sched.submit(8, 8.0, frame(8))
    assert [b.frame_index for b in sched.drain(timeout=10)] == [8]
    assert [c[0] for c in det.calls] == [0, 8]
    sched.close()
    with pytest.raises(RuntimeError, match="close"):
        sched.submit(10, 10.0, frame(10))


@pytest.mark.parametrize("asynchronous", [False, True])
def test_denied_class_never_leaves_the_scheduler(asynchronous):
    with DetectionScheduler(PixelDetector(), every_n=1, asynchronous=asynchronous, deny=["person"]) as sched:
        sched.submit(0, 0.0, frame(0))
        (batch,) = sched.drain(timeout=10)
    assert [d.class_name for d in batch.detections] == ["cup"]
    with DetectionScheduler(PixelDetector(), every_n=1, allow=["person"]) as sched:
        sched.submit(0, 0.0, frame(0))
        assert [d.class_name for d in sched.poll()[0].detections] == ["person"]


def test_class_filter_rejects_unknown_names():
    with pytest.raises(ValueError, match="deny.*unicorn"):
        ClassFilter(deny=["unicorn"])
    f = ClassFilter(allow=["cup", "tv"], deny=["tv"])
    assert [f.keeps(c) for c in ("cup", "tv", "person")] == [True, False, False]


def test_worker_errors_reach_the_caller():
    class Broken:
        name, classes = "broken", ()

        def detect(self, rgb, frame_index=None, timestamp=None):
            raise ZeroDivisionError("boom")

    with DetectionScheduler(Broken(), every_n=1, asynchronous=True) as sched:
        sched.submit(0, 0.0, frame(0))
        with pytest.raises(RuntimeError, match="broken") as err:
            sched.drain(timeout=10)
        assert isinstance(err.value.__cause__, ZeroDivisionError)


def test_plain_user_detector_without_frame_arguments():
    class Plain:
        name, classes = "plain", ("cup",)

        def detect(self, rgb):
            return [Detection(0, 0, 2, 2, "cup", 41, 0.5)]

    sched = DetectionScheduler(Plain(), every_n=1)
    sched.submit(5, 0.5, frame(5))
    assert sched.poll()[0].detections[0].frame_index == 5


def test_scheduler_from_config_with_replay(tmp_path):
    path = write_jsonl(tmp_path / "d.jsonl", [(i, [Detection(i, 0, 5, 5, "cup", 41, 0.9)]) for i in range(0, 12, 3)])
    cfg = DetectionConfig(detector=f"replay:{path}", every_n=3, deny=["tv"], asynchronous=False)
    sched = create_scheduler(cfg)
    for i in range(12):
        sched.submit(i, i / 30, frame(i))
    assert [(b.frame_index, b.detections[0].x_left) for b in sched.poll()] == [(0, 0), (3, 3), (6, 6), (9, 9)]
    with pytest.raises(ValueError, match="every_n"):
        DetectionScheduler(PixelDetector(), every_n=0)


def test_job_thread_inline_runs_on_submit_and_raises_there():
    from detection.job_thread import JobThread

    calls = []
    jobs = JobThread(lambda x: calls.append(x) or 2 * x, "inline", inline=True)
    assert jobs.submit(3) and jobs.submit(4)  # never busy: both run, in order
    assert calls == [3, 4] and not jobs.busy and jobs.wait_idle(0)
    assert jobs.take() == ([6, 8], None) and jobs.take() == ([], None)
    failing = JobThread(lambda x: 1 / x, "inline", inline=True)
    with pytest.raises(ZeroDivisionError):
        failing.submit(0)  # the caller's own error, not one handed over by take()
    assert failing.take() == ([], None)
    jobs.close()
