"""The ``stages_ms`` block of summary.json: mean milliseconds of every stage of a run, including
the ones off the SLAM loop's thread (reading, writing) and what they still cost the loop (waits)."""

from __future__ import annotations

import numpy as np

from objectfusion.run.frame_prefetch import FramePrefetcher
from objectfusion.run.image_writer_thread import BackgroundWriter


def _mean(values) -> float:
    return float(np.mean(values)) if len(values) else 0.0


def stage_summary(timings: dict[str, list[float]], reader: FramePrefetcher, writer: BackgroundWriter,
                  finish_ms: dict[str, float]) -> dict[str, float]:
    """Per stage, mean ms per call: ``read`` (decoding a frame, on the reader thread),
    ``read_wait`` (the loop waiting for a frame: 0 when the reader keeps ahead), ``slam``,
    the semantic stages per processed frame (``detector``, ``targets``, ``labelling``,
    ``segmentation``), ``write`` (a processed frame's images, on the writer thread), ``write_wait``
    (the loop blocked on a full write queue), and the end-of-run writes in ``finish_ms`` (once)."""
    out = {"read": _mean(reader.read_ms), "read_wait": _mean(reader.wait_ms)}
    for key in ("slam", "detect_submit", "detector", "targets", "label_select", "labelling", "segmentation"):
        if timings.get(f"{key}_ms"):
            out[key] = _mean(timings[f"{key}_ms"])
    out["write"] = _mean(writer.write_ms)
    out["write_wait"] = _mean(writer.wait_ms)
    out.update(finish_ms)
    return out
