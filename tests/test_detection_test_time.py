"""Test-time options of the detection stage: tiling and class-specific score thresholds."""

import numpy as np
import pytest

from detection.class_thresholds import ClassThresholdDetector, parse_class_thresholds
from detection.config import DetectionConfig
from detection.tiling import TiledDetector, tile_windows
from detection.types import Detection


class BlobDetector:
    """Finds the bright square of an image, but only when it covers >= 1 % of the input (a fixed
    input size makes small objects vanish): box in input pixels, class mouse."""

    name = "blob"

    def detect(self, rgb, frame_index=None, timestamp=None):
        ys, xs = np.nonzero(rgb[:, :, 0] > 128)
        if len(xs) < 0.01 * rgb.shape[0] * rgb.shape[1]:
            return []
        return [Detection(float(xs.min()), float(ys.min()), float(xs.max() - xs.min() + 1), float(ys.max() - ys.min() + 1),
                          "mouse", 64, 0.5)]


def test_tile_windows_cover_the_frame_with_overlap():
    w = tile_windows(640, 480, 2, 1, 0.25)
    assert w[0][0] == 0 and w[-1][2] == 640 and all(y0 == 0 and y1 == 480 for _, y0, _, y1 in w)
    assert w[0][2] - w[1][0] == pytest.approx(0.25 * (w[0][2] - w[0][0]), abs=1)


def test_tiling_finds_a_small_object_at_its_frame_position():
    """A 44x44 square (0.63 % of 640x480) is missed on the full frame, found in the right tile
    (366x480: 1.1 %) and reported in frame pixels."""
    img = np.zeros((480, 640, 3), np.uint8)
    img[300:344, 500:544] = 255
    inner = BlobDetector()
    assert inner.detect(img) == []
    out = TiledDetector(inner, 2, 1, 0.25).detect(img)
    assert len(out) == 1
    d = out[0]
    assert (d.x_left, d.y_top, d.width, d.height) == (500.0, 300.0, 44.0, 44.0)
    with pytest.raises(ValueError, match="2 tiles"):
        TiledDetector(inner, 1, 1)


def test_class_thresholds_filter_per_class():
    class Fixed:
        def detect(self, rgb, frame_index=None, timestamp=None):
            return [Detection(0, 0, 5, 5, "keyboard", 66, 0.31), Detection(0, 0, 5, 5, "person", 0, 0.4),
                    Detection(0, 0, 5, 5, "person", 0, 0.5)]

    th = parse_class_thresholds(["keyboard=0.3", "person=0.45"])
    assert th == {"keyboard": 0.3, "person": 0.45}
    out = ClassThresholdDetector(Fixed(), th, 0.35).detect(None)
    assert [(d.class_name, d.score) for d in out] == [("keyboard", 0.31), ("person", 0.5)]
    with pytest.raises(ValueError, match="class_score_thresholds"):
        parse_class_thresholds(["keybord=0.3"])
    with pytest.raises(ValueError, match="class=score"):
        parse_class_thresholds(["0.3"])


def test_factory_wraps_the_bundled_detector():
    from detection.factory import create_from_config

    det = create_from_config(DetectionConfig(detector="nanodet", device="cpu", tiles_cols=2, tiles_rows=1,
                                             class_score_thresholds=["keyboard=0.3"]))
    assert isinstance(det, ClassThresholdDetector) and isinstance(det.inner, TiledDetector)
    assert det.inner.inner.score_threshold == pytest.approx(0.3) and det.default == pytest.approx(0.35)


def test_tiles_every_k_th_call_and_the_schedule_survives_a_checkpoint():
    """tiles_every=2: the small square (found only in a tile) is reported on calls 0, 2, 4 and not
    on 1, 3; the tiles cost 2 inner calls on the tiled calls and none on the others. A detector
    whose call counter is restored continues the same schedule."""
    from detection.tiling import find_tiled

    img = np.zeros((480, 640, 3), np.uint8)
    img[300:344, 500:544] = 255

    class Counting(BlobDetector):
        n = 0

        def detect(self, rgb, frame_index=None, timestamp=None):
            self.n += 1
            return super().detect(rgb)

    inner = Counting()
    det = TiledDetector(inner, 2, 1, 0.25, every=2)
    found, calls = [], []
    for _ in range(5):
        before = inner.n
        found.append(len(det.detect(img)))
        calls.append(inner.n - before)
    assert found == [1, 0, 1, 0, 1] and calls == [3, 1, 3, 1, 3]
    resumed = TiledDetector(Counting(), 2, 1, 0.25, every=2)
    resumed.calls = det.calls  # what the pipeline's checkpoint restores
    assert len(resumed.detect(img)) == 0 and len(resumed.detect(img)) == 1
    wrapped = ClassThresholdDetector(det, {}, 0.0)
    assert find_tiled(wrapped) is det and find_tiled(inner) is None
    with pytest.raises(ValueError, match="every"):
        TiledDetector(inner, 2, 1, every=0)
