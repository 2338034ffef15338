"""Border-seeded RANSAC plane removal on ray-cast box-on-floor scenes with known planes."""

import numpy as np
import pytest

from objectfusion.labelling.analytic_scene import AnalyticBox, look_at, raycast_view
from objectfusion.labelling.config import RansacConfig
from objectfusion.labelling.plane_ransac import border_sides, fit_plane_border_seeded
from surfels.camera import Intrinsics

K = Intrinsics(320, 240, 262.5, 262.5, 159.5, 119.5)


def _box_points(view, box, margin):
    x0, y0, x1, y1 = box[:4]
    x0, y0, x1, y1 = x0 - margin, y0 - margin, x1 + margin, y1 + margin
    v, u = np.mgrid[0:K.height, 0:K.width]
    sel = (view.index >= 0) & (u >= x0) & (u < x1) & (v >= y0) & (v < y1)
    uv = np.stack([u[sel], v[sel]], 1).astype(float)
    return view.vertex[sel].astype(float), uv, view.class_mask[sel] > 0, (x0, y0, x1, y1)


def _check_floor(fit, pts, is_obj):
    assert fit is not None
    n = fit.normal * np.sign(fit.normal[2])
    assert n @ np.array([0.0, 0.0, 1.0]) > 0.999  # floor z = 0: normal (0, 0, 1), d = 0
    assert abs(fit.d) < 2e-3
    floor = ~is_obj
    assert fit.inliers[floor].mean() > 0.99
    # the box keeps its points except a sliver within the threshold of the floor
    box_pts = pts[is_obj]
    assert not fit.inliers[is_obj][box_pts[:, 2] > 0.02].any()


def test_removes_floor_under_a_small_box():
    view = raycast_view(K, look_at((0.0, -1.2, 1.0), (0, 0, 0.1)), [AnalyticBox((-0.1, -0.1, 0), (0.1, 0.1, 0.25), 41, 1)])
    pts, uv, is_obj, box = _box_points(view, view.boxes[0], 12)
    fit = fit_plane_border_seeded(pts, uv, box, RansacConfig(), np.random.default_rng(0))
    _check_floor(fit, pts, is_obj)


def test_border_seeding_picks_the_floor_when_the_box_top_is_bigger():
    # Looking steeply down on a wide, flat box: its top face holds far more points than the floor
    # visible in the detection box, so "most inliers over all points" removes the object's face.
    view = raycast_view(K, look_at((0.0, -0.3, 1.3), (0, 0, 0.05)), [AnalyticBox((-0.25, -0.25, 0), (0.25, 0.25, 0.15), 56, 1)])
    pts, uv, is_obj, box = _box_points(view, view.boxes[0], 12)
    top = np.abs(pts[:, 2] - 0.15) < 1e-4
    floor = np.abs(pts[:, 2]) < 1e-4
    assert top.sum() > 1.5 * floor.sum()  # the object's face is the dominant plane in the box
    plain = [fit_plane_border_seeded(pts, uv, box, RansacConfig(score_on_border=False), np.random.default_rng(s)).d
             for s in range(5)]
    assert sum(abs(d + 0.15) < 2e-3 for d in plain) >= 3  # plain "most inliers" takes the top face
    for seed in range(5):
        fit = fit_plane_border_seeded(pts, uv, box, RansacConfig(), np.random.default_rng(seed))
        _check_floor(fit, pts, is_obj)


def test_seeded_rng_is_reproducible_and_sides_are_right():
    view = raycast_view(K, look_at((0.0, -1.2, 1.0), (0, 0, 0.1)), [AnalyticBox((-0.1, -0.1, 0), (0.1, 0.1, 0.25), 41, 1)])
    pts, uv, _, box = _box_points(view, view.boxes[0], 12)
    a = fit_plane_border_seeded(pts, uv, box, RansacConfig(), np.random.default_rng(3))
    b = fit_plane_border_seeded(pts, uv, box, RansacConfig(), np.random.default_rng(3))
    np.testing.assert_array_equal(a.inliers, b.inliers)
    sides = border_sides(np.array([[0.5, 50.0], [99.0, 50.0], [50.0, 1.0], [50.0, 98.0], [50.0, 50.0]]),
                         (0, 0, 100, 100), RansacConfig(border_band_fraction=0.1))
    assert sides.tolist() == [0, 1, 2, 3, -1]


def test_no_dominant_plane_gives_none():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(500, 3))
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)  # a sphere has no plane holding 10 % of it
    uv = rng.uniform(0, 100, size=(500, 2))
    assert fit_plane_border_seeded(pts, uv, (0, 0, 100, 100), RansacConfig(distance_threshold_m=0.005), rng) is None


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match="pixel_uv"):
        fit_plane_border_seeded(np.zeros((10, 3)), np.zeros((9, 2)), (0, 0, 1, 1), RansacConfig(), np.random.default_rng())


def test_batched_fit_equals_one_call_per_box():
    from objectfusion.labelling.plane_ransac import fit_planes_border_seeded

    view = raycast_view(K, look_at((0.0, -1.2, 1.0), (0, 0, 0.1)),
                        [AnalyticBox((-0.3, -0.1, 0), (-0.1, 0.1, 0.25), 41, 1), AnalyticBox((0.1, -0.1, 0), (0.3, 0.1, 0.1), 73, 2)])
    parts = [_box_points(view, b, m) for b in view.boxes for m in (4, 12)]
    # plus a box too small for a plane search and one whose points hold no plane
    rng = np.random.default_rng(1)
    sphere = rng.normal(size=(300, 3))
    sphere /= np.linalg.norm(sphere, axis=1, keepdims=True)
    parts += [(parts[0][0][:5], parts[0][1][:5], None, parts[0][3]),
              (sphere, rng.uniform(0, 100, size=(300, 2)), None, (0, 0, 100, 100))]
    cfg = RansacConfig(distance_threshold_m=0.005)
    one = [fit_plane_border_seeded(p, uv, box, cfg, np.random.default_rng(3 + i)) for i, (p, uv, _, box) in enumerate(parts)]
    batch = []
    for i, (p, uv, _, box) in enumerate(parts):  # same generator state per box as above
        batch += fit_planes_border_seeded(p, uv, np.array([len(p)]), [box], cfg, np.random.default_rng(3 + i))
    shared_rng_one = []
    g = np.random.default_rng(11)
    for p, uv, _, box in parts:
        shared_rng_one.append(fit_plane_border_seeded(p, uv, box, cfg, g))
    g = np.random.default_rng(11)
    shared_batch = fit_planes_border_seeded(np.concatenate([p for p, *_ in parts]), np.concatenate([uv for _, uv, *_ in parts]),
                                            np.array([len(p) for p, *_ in parts]), [box for *_, box in parts], cfg, g)
    assert one[-1] is None and one[-2] is None and all(f is not None for f in one[:4])
    for a, b in list(zip(one, batch)) + list(zip(shared_rng_one, shared_batch)):
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_array_equal(a.inliers, b.inliers)
            np.testing.assert_array_equal(a.normal, b.normal)
            assert a.d == b.d
