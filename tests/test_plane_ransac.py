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


def test_extra_plane_removes_the_second_support_surface_not_the_object_face():
    # A flat object (a laptop base: 30 x 20 x 4 cm) on a table top (z = 0.7) against the wall behind
    # (y = 0.3), its tight box seen from the front and above: the ring around the box shows the
    # wall above it and the table top below and beside it. The paper's single plane removes one
    # of them; the other, left in, would join the object to its neighbour in the clustering. The
    # object's own top face (z = 0.74, a large plane inside the box that does not continue outside
    # it) must never be removed.
    table = AnalyticBox((-0.6, -0.4, 0.0), (0.6, 0.3, 0.7), 60, 1)
    obj = AnalyticBox((-0.15, 0.1, 0.7), (0.15, 0.3, 0.74), 63, 2)
    view = raycast_view(K, look_at((0.0, -0.9, 1.25), (0.0, 0.2, 0.72)), [table, obj], wall_y=0.3)
    box = next(b for b in view.boxes if b[5] == 2)
    pts, uv, _, ring_box = _box_points(view, box, 12)
    on_table = (np.abs(pts[:, 2] - 0.7) < 1e-4) & (pts[:, 1] < 0.3 - 1e-4)
    on_wall = np.abs(pts[:, 1] - 0.3) < 1e-4
    # (the face's back sliver within the threshold of the wall aside)
    top_face = (np.abs(pts[:, 2] - 0.74) < 1e-4) & (pts[:, 1] < 0.3 - 0.02)
    assert on_table.sum() > 20 and on_wall.sum() > 20 and top_face.sum() > 20
    both = 0
    for seed in range(6):
        one = fit_plane_border_seeded(pts, uv, box[:4], RansacConfig(extra_planes=0), np.random.default_rng(seed))
        assert one is not None and not one.extra
        # one plane cannot take both support surfaces
        assert min(one.inliers[on_table].mean(), one.inliers[on_wall].mean()) < 0.5
        fit = fit_plane_border_seeded(pts, uv, box[:4], RansacConfig(), np.random.default_rng(seed))
        assert fit is not None and len(fit.extra) == 1
        # the extra plane never takes the object's top face (it does not continue outside the box)
        for n, d in fit.extra:
            assert np.all(np.abs(pts[top_face] @ n + d) > RansacConfig().distance_threshold_m)
        # the extra plane only adds inliers to the first one's
        assert np.all(fit.inliers[one.inliers])
        normals = [np.abs(fit.normal)] + [np.abs(n) for n, _ in fit.extra]
        if (any(n[2] > 0.99 for n in normals) and any(n[1] > 0.99 for n in normals)  # table top + wall
                and fit.inliers[on_table].mean() > 0.95 and fit.inliers[on_wall].mean() > 0.95):
            both += 1
    # Measured: 5 of 6 seeds remove both (seed 4's first plane is a poor one through the
    # table-wall corner; the extra plane then takes the table top and 30 % of the wall is left).
    assert both >= 4


def test_extra_plane_removes_only_its_part_connected_to_the_ring(monkeypatch):
    # A taller box behind a shorter one: the top of the front box (z = 0.18) shows in the ring
    # under the back box's detection box and is found as an extra plane. That plane also cuts
    # the back box's front face in a band around z = 0.18; removing that band would split the
    # object in two. Only the inliers joined to the ring's inliers (the front box's top) go.
    import objectfusion.labelling.plane_ransac as pr
    from surfels.camera import Intrinsics as _I

    k = _I(640, 480, 525.0, 525.0, 319.5, 239.5)
    objs = [AnalyticBox((0.0, -0.2, 0.0), (0.15, -0.05, 0.18), 41, 1), AnalyticBox((0.0, 0.25, 0.0), (0.15, 0.4, 0.22), 41, 2)]
    view = raycast_view(k, look_at((-0.05, -1.6, 1.1), (0.0, 0.05, 0.05)), objs, wall_y=1.2)
    box = next(b for b in view.boxes if b[5] == 2)
    v, u = np.mgrid[0:k.height, 0:k.width]
    x0, y0, x1, y1 = box[:4]
    sel = (view.index >= 0) & (u >= x0 - 12) & (u < x1 + 12) & (v >= y0 - 12) & (v < y1 + 12)
    uv = np.stack([u[sel], v[sel]], 1).astype(float)
    pts, inst = view.vertex[sel].astype(float), view.instance_mask[sel]
    band = (inst == 2) & (np.abs(pts[:, 2] - 0.18) < 0.012)
    assert band.sum() > 50 and (inst == 1).sum() > 50
    for seed in range(3):
        fit = fit_plane_border_seeded(pts, uv, box[:4], RansacConfig(), np.random.default_rng(seed))
        assert len(fit.extra) == 1 and abs(fit.extra[0][0][2]) > 0.99 and abs(abs(fit.extra[0][1]) - 0.18) < 2e-3
        assert fit.inliers[inst == 1].mean() > 0.95 and not fit.inliers[band].any()
        # pixel level: the band stays where its grid sample is no inlier
        assert not fit.on_plane(pts[band], RansacConfig().distance_threshold_m, fit.inliers[band]).any()
    monkeypatch.setattr(pr, "_connected_to_ring", lambda inliers, *a: inliers)
    fit = fit_plane_border_seeded(pts, uv, box[:4], RansacConfig(), np.random.default_rng(0))
    assert fit.inliers[band].mean() > 0.9  # without the connectivity rule the band goes too
