"""Lens undistortion of registered RGB-D frames (objectfusion.datasets.undistort)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from objectfusion.datasets import DatasetConfig, DatasetError, open_dataset
from objectfusion.datasets.intrinsics import TUM_DISTORTION, read_intrinsics_file
from objectfusion.datasets.undistort import Undistorter
from surfels.camera import Intrinsics

K = Intrinsics(640, 480, 517.3, 516.5, 318.6, 255.3)
FR1 = TUM_DISTORTION["fr1"]


def _distorted_pixel(u: float, v: float, coeffs) -> tuple[float, float]:
    """Where a pinhole pixel (u, v) lands in the image of the distorted camera (OpenCV model)."""
    M = np.array([[K.fx, 0, K.cx], [0, K.fy, K.cy], [0, 0, 1.0]])
    ray = np.array([[(u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0]])
    p, _ = cv2.projectPoints(ray, np.zeros(3), np.zeros(3), M, np.asarray(coeffs, float))
    return float(p[0, 0, 0]), float(p[0, 0, 1])


@pytest.mark.parametrize("uv", [(100.0, 80.0), (560.0, 420.0), (330.0, 250.0), (50.0, 400.0)])
def test_a_point_returns_to_its_pinhole_pixel(uv):
    u, v = uv
    du, dv = _distorted_pixel(u, v, FR1)
    assert np.hypot(du - u, dv - v) > (3.0 if abs(u - K.cx) > 200 else 0.0)  # the lens moved it
    color = np.zeros((480, 640, 3), np.uint8)
    depth = np.zeros((480, 640), np.float32)
    iu, iv = int(round(du)), int(round(dv))
    color[iv - 1 : iv + 2, iu - 1 : iu + 2] = 255
    depth[iv - 1 : iv + 2, iu - 1 : iu + 2] = 1.5
    c, d = Undistorter(K, FR1)(color, depth)
    ys, xs = np.nonzero(d)
    assert len(xs) > 0
    assert abs(xs.mean() - u) < 1.0 and abs(ys.mean() - v) < 1.0
    w = c[..., 0].astype(float)
    assert abs((w * np.arange(640)[None]).sum() / w.sum() - u) < 1.0
    assert abs((w * np.arange(480)[:, None]).sum() / w.sum() - v) < 1.0


def test_depth_is_resampled_by_nearest_neighbour():
    rng = np.random.default_rng(0)
    depth = rng.choice(np.array([0.0, 1.0, 2.0, 3.5], np.float32), size=(480, 640))
    color = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    _, d = Undistorter(K, FR1)(color, depth)
    assert set(np.unique(d).tolist()) <= {0.0, 1.0, 2.0, 3.5}  # no averaged depths across edges


def test_dataset_undistorts_when_camera_json_has_dist(tmp_path):
    for name in ("rgb", "depth"):
        (tmp_path / name).mkdir()
    color = np.zeros((480, 640, 3), np.uint8)
    u, v = 560.0, 420.0
    du, dv = _distorted_pixel(u, v, FR1)
    iu, iv = int(round(du)), int(round(dv))
    color[iv - 1 : iv + 2, iu - 1 : iu + 2] = 255
    depth = np.full((480, 640), 5000, np.uint16)
    cv2.imwrite(str(tmp_path / "rgb" / "1.0.png"), color)
    cv2.imwrite(str(tmp_path / "depth" / "1.0.png"), depth)
    (tmp_path / "rgb.txt").write_text("1.0 rgb/1.0.png\n")
    (tmp_path / "depth.txt").write_text("1.0 depth/1.0.png\n")
    (tmp_path / "associations.txt").write_text("1.0 rgb/1.0.png 1.0 depth/1.0.png\n")
    cam = {"width": 640, "height": 480, "fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy, "depth_scale": 5000.0,
           "dist": list(FR1)}
    (tmp_path / "camera.json").write_text(json.dumps(cam))
    on = open_dataset(tmp_path)[0]
    off = open_dataset(tmp_path, DatasetConfig(undistort=False))[0]
    assert np.array_equal(off.color, color) and np.allclose(off.depth, 1.0)
    ys, xs = np.nonzero(on.color[..., 0])
    assert abs(xs.mean() - u) < 1.0 and abs(ys.mean() - v) < 1.0
    assert on.depth[240, 320] == pytest.approx(1.0)  # centre: depth values are kept, not scaled
    cam["dist"] = [0.1, "x"]
    (tmp_path / "camera.json").write_text(json.dumps(cam))
    with pytest.raises(DatasetError, match="dist"):
        read_intrinsics_file(tmp_path / "camera.json")


def test_zero_distortion_reads_as_pinhole(tmp_path):
    cam = {"width": 640, "height": 480, "fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0, "depth_scale": 1000.0,
           "dist": [0, 0, 0, 0, 0]}
    (tmp_path / "camera.json").write_text(json.dumps(cam))
    assert read_intrinsics_file(tmp_path / "camera.json").distortion is None
