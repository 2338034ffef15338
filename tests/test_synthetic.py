"""Synthetic ground-truth generator: determinism, geometry, labels, noise model, disk round trip."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

import open3d.core as o3c

from surfels.camera import backproject
from surfels.trajectory import read_tum_trajectory
from objectfusion.synthetic import PRESETS, GroundTruthLabels, SyntheticConfig, SyntheticSequence, write_sequence
from objectfusion.synthetic.config import DepthNoiseConfig, TrajectoryConfig
from objectfusion.synthetic.noise import axial_sigma, depth_edges, noisy_depth
from objectfusion.synthetic.renderer import _transform_rays
from objectfusion.synthetic.trajectory import camera_path, path_speeds

SMALL = dict(width=160, height=120)


def _frames_equal(a, b) -> bool:
    return (
        np.array_equal(a.color, b.color)
        and np.array_equal(a.depth, b.depth)
        and np.array_equal(a.gt_pose, b.gt_pose)
        and np.array_equal(a.extras["class_mask"], b.extras["class_mask"])
        and np.array_equal(a.extras["instance_mask"], b.extras["instance_mask"])
        and a.extras["boxes"] == b.extras["boxes"]
    )


def test_same_seed_is_bit_identical_and_other_seed_differs():
    a = SyntheticSequence("moving", frames=12, seed=3, **SMALL)
    b = SyntheticSequence("moving", frames=12, seed=3, **SMALL)
    c = SyntheticSequence("moving", frames=12, seed=4, **SMALL)
    for i in (0, 7):
        assert _frames_equal(a[i], b[i])
    # iteration (frames rendered on worker threads) gives the same frames as random access
    frames = list(a)
    assert all(_frames_equal(f, b[i]) for i, f in enumerate(frames))
    one = SyntheticConfig()
    one.render_workers = 1
    assert _frames_equal(list(SyntheticSequence("moving", frames=12, seed=3, config=one, **SMALL))[7], frames[7])
    assert not np.array_equal(a[7].color, c[7].color)
    assert not np.allclose(a.poses, c.poses)


def _warp_residuals(seq_i, seq_j, K) -> np.ndarray:
    """|z of frame i's points seen from camera j - depth_j bilinearly sampled there| (metres)."""
    fi, fj = seq_i, seq_j
    pts_c = backproject(fi.depth, K).reshape(-1, 3)
    valid = fi.depth.reshape(-1) > 0
    T_ji = np.linalg.inv(fj.gt_pose) @ fi.gt_pose
    p = pts_c[valid] @ T_ji[:3, :3].T + T_ji[:3, 3]
    z = p[:, 2]
    u = K.fx * p[:, 0] / z + K.cx
    v = K.fy * p[:, 1] / z + K.cy
    H, W = fj.depth.shape
    inside = (z > 0.1) & (u >= 0) & (v >= 0) & (u < W - 1) & (v < H - 1)
    u, v, z = u[inside], v[inside], z[inside]
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    a, b = u - u0, v - v0
    d = fj.depth
    n = np.stack([d[v0, u0], d[v0, u0 + 1], d[v0 + 1, u0], d[v0 + 1, u0 + 1]])
    # skip samples that straddle a depth discontinuity (occlusion boundaries)
    smooth = (n.min(axis=0) > 0) & (n.max(axis=0) - n.min(axis=0) < 0.05)
    zj = (1 - a) * (1 - b) * n[0] + a * (1 - b) * n[1] + (1 - a) * b * n[2] + a * b * n[3]
    return np.abs(z - zj)[smooth]


def test_noise_free_depth_warps_onto_later_frame_with_gt_poses():
    seq = SyntheticSequence("multi", frames=60, seed=0, noise=False, width=320, height=240)
    K = seq.intrinsics
    for i, j in ((10, 15), (0, 45)):
        fi, fj = seq[i], seq[j]
        moved = np.linalg.norm(fi.gt_pose[:3, 3] - fj.gt_pose[:3, 3])
        assert moved > 0.02  # the check needs real motion between the two views
        res = _warp_residuals(fi, fj, K)
        assert res.size > 0.5 * K.width * K.height
        assert np.median(res) < 0.002, (i, j, np.median(res))
    # negative control: the same check with a wrong pose convention (T_cw read as T_wc) fails
    fi, fj = seq[0], seq[45]
    fi.gt_pose, fj.gt_pose = np.linalg.inv(fi.gt_pose), np.linalg.inv(fj.gt_pose)
    bad = _warp_residuals(fi, fj, K)
    assert bad.size == 0 or np.median(bad) > 0.01


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_boxes_and_masks_agree(preset):
    seq = SyntheticSequence(preset, frames=40, seed=1, **SMALL)
    ids = {o.instance_id: o for o in seq.objects}
    seen = 0
    for i in (0, 20, 39):
        f = seq[i]
        inst, cls = f.extras["instance_mask"], f.extras["class_mask"]
        assert inst.dtype == np.uint16 and cls.dtype == np.uint8 and inst.shape == (120, 160)
        assert np.array_equal(inst > 0, cls > 0)
        boxes = {b["instance_id"]: b for b in f.extras["boxes"]}
        present = set(np.unique(inst)) - {0}
        assert present == set(boxes)
        for iid, b in boxes.items():
            rows, cols = np.nonzero(inst == iid)
            assert (b["x_left"], b["y_top"]) == (cols.min(), rows.min())
            assert (b["width"], b["height"]) == (cols.max() - cols.min() + 1, rows.max() - rows.min() + 1)
            assert np.all(cls[inst == iid] == ids[iid].class_id + 1)
            assert b["class_name"] == ids[iid].class_name and b["class_id"] == ids[iid].class_id
            assert 0.0 < b["visibility"] <= 1.0
            assert b["visible_pixels"] == len(rows) and b["visibility"] == pytest.approx(len(rows) / b["unoccluded_pixels"])
            seen += 1
    assert seen >= 3


def test_occlusion_preset_occludes_and_visibility_is_exact():
    seq = SyntheticSequence("occlusion", frames=90, seed=0, **SMALL)
    vis = [b["visibility"] for i in range(0, 90, 15) for b in seq[i].extras["boxes"]]
    assert min(vis) < 0.7  # some object is well hidden by another along the sweep
    # brute force: the object alone, rendered over the whole image, covers unoccluded_pixels pixels
    f = seq[45]
    rays = seq.renderer.rays(f.gt_pose)
    for b in f.extras["boxes"]:
        scene = seq.renderer._object_scenes[b["instance_id"]]
        alone = scene.test_occlusions(o3c.Tensor.from_numpy(rays)).numpy()
        assert int(alone.sum()) == b["unoccluded_pixels"]
        assert b["truncated"] == bool(alone[0].any() or alone[-1].any() or alone[:, 0].any() or alone[:, -1].any())


def test_moving_preset_obstacle_moves():
    seq = SyntheticSequence("moving", frames=91, seed=0, **SMALL)
    movers = [o for o in seq.objects if o.moving]
    assert len(movers) == 1 and movers[0].class_name == "person"
    assert all(not o.moving for o in seq.objects if o is not movers[0])
    pid = movers[0].instance_id
    centroids = []
    for i in (30, 60, 90):
        f = seq[i]
        assert pid in f.extras["object_poses"]
        rows, cols = np.nonzero(f.extras["instance_mask"] == pid)
        assert len(cols) > 50
        assert np.all(f.extras["class_mask"][rows, cols] == 1)  # person is COCO class 0
        centroids.append(cols.mean())
    assert abs(centroids[-1] - centroids[0]) > 10  # pixels at 160 px width
    p = seq.obstacle_poses
    assert np.linalg.norm(p[90, :3, 3] - p[30, :3, 3]) > 0.5


def test_write_and_read_back(tmp_path):
    seq = SyntheticSequence("moving", frames=4, seed=2, **SMALL)
    out = write_sequence(seq, tmp_path / "s")
    gt = GroundTruthLabels(out)
    assert len(gt) == 4 and np.allclose(gt.timestamps, np.arange(4) / 30.0)
    assert [o.to_dict() for o in gt.objects] == [o.to_dict() for o in seq.objects]
    stamps, poses = read_tum_trajectory(out / "groundtruth.txt")
    assert np.allclose(poses, seq.poses, atol=1e-6)
    assert np.array_equal(seq.pose(3), seq[3].gt_pose) and seq.timestamp(3) == seq[3].timestamp == 0.1
    cam = json.loads((out / "camera.json").read_text())
    K = seq.intrinsics
    assert (cam["width"], cam["height"], cam["fx"], cam["fy"], cam["cx"], cam["cy"], cam["depth_scale"]) == (
        K.width, K.height, K.fx, K.fy, K.cx, K.cy, 5000.0)
    assoc = (out / "associations.txt").read_text().splitlines()
    assert assoc[1].split() == ["0.033333", "rgb/000001.png", "0.033333", "depth/000001.png"]
    for i in range(4):
        f = seq[i]
        depth_png = cv2.imread(str(out / "depth" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert depth_png.dtype == np.uint16
        assert np.max(np.abs(depth_png / 5000.0 - f.depth)) <= 1.0 / 5000.0
        assert np.array_equal(depth_png == 0, f.depth == 0)
        rgb = cv2.cvtColor(cv2.imread(str(out / "rgb" / f"{i:06d}.png")), cv2.COLOR_BGR2RGB)
        assert np.array_equal(rgb, f.color)
        assert np.array_equal(gt.class_mask(i), f.extras["class_mask"])
        assert np.array_equal(gt.instance_mask(i), f.extras["instance_mask"])
        assert gt.boxes(i) == f.extras["boxes"]
    person = next(o for o in seq.objects if o.moving)
    t, T = gt.object_poses(person.instance_id)
    assert np.allclose(T, seq.obstacle_poses, atol=1e-6)
    scene = json.loads((out / "scene.json").read_text())
    assert scene["format"] == "objectfusion-synthetic" and scene["preset"] == "moving" and scene["frames"] == 4
    assert len(list((out / "meshes").glob("*.ply"))) == len(seq.objects)


def test_bad_input_is_rejected(tmp_path):
    with pytest.raises(ValueError, match="unknown synthetic preset"):
        SyntheticSequence("nope", frames=2)
    with pytest.raises(ValueError, match="frames"):
        SyntheticSequence("single", frames=0)
    with pytest.raises(FileNotFoundError, match="scene.json"):
        GroundTruthLabels(tmp_path)
    with pytest.raises(IndexError):
        SyntheticSequence("single", frames=2, **SMALL)[2]


def test_axial_noise_has_configured_sigma_at_known_depth():
    cfg = DepthNoiseConfig(disparity_step_px=0.0, edge_dropout=0.0, random_dropout=0.0)
    z = np.full((400, 400), 2.0, np.float32)
    noisy = noisy_depth(z, np.ones_like(z), 525.0, np.random.default_rng(0), cfg)
    sigma = 0.0012 + 0.0019 * (2.0 - 0.4) ** 2
    assert axial_sigma(np.float32(2.0), cfg) == pytest.approx(sigma)
    diff = noisy - z
    assert abs(diff.mean()) < 1e-4
    assert diff.std() == pytest.approx(sigma, rel=0.03)
    # with quantisation on, depth lands on the 1/8-pixel disparity grid
    q = noisy_depth(z, np.ones_like(z), 525.0, np.random.default_rng(0), DepthNoiseConfig(edge_dropout=0.0, random_dropout=0.0))
    steps = 525.0 * 0.075 / q[q > 0] / 0.125
    assert np.allclose(steps, np.round(steps), atol=1e-2)
    assert len(np.unique(q)) < 20


def test_range_and_grazing_limits_give_missing_depth():
    z = np.array([[0.3, 1.0, 6.0, 1.0]], np.float32)
    cos = np.array([[1.0, 1.0, 1.0, np.cos(np.radians(85))]], np.float32)
    out = noisy_depth(z, cos, 525.0, np.random.default_rng(0), DepthNoiseConfig(edge_dropout=0.0, random_dropout=0.0))
    assert out[0, 0] == 0 and out[0, 1] > 0 and out[0, 2] == 0 and out[0, 3] == 0


def test_sequence_noise_matches_model_and_drops_depth_edges():
    clean = SyntheticSequence("multi", frames=2, seed=0, noise=False, width=320, height=240)
    noisy = SyntheticSequence("multi", frames=2, seed=0, noise=True, width=320, height=240)
    c, n = clean[1].depth, noisy[1].depth
    assert np.array_equal(clean[1].extras["instance_mask"], noisy[1].extras["instance_mask"])
    assert np.all(c > 0)  # closed room: exact depth everywhere
    cfg = noisy.config.depth_noise
    edges = depth_edges(c, cfg.edge_relative_jump, cfg.edge_band_px)
    assert edges.sum() > 200
    assert np.mean(n[edges] == 0) > 0.6
    band = (c > 1.4) & (c < 1.8) & ~edges & (n > 0)
    assert band.sum() > 1000
    diff = (n - c)[band]
    zq = 1.6
    quant = zq**2 / (525.0 / 2 * 0.075) * 0.125  # depth step of one disparity step at 320 px width
    expected = np.sqrt(axial_sigma(zq, cfg) ** 2 + quant**2 / 12)
    assert 0.6 * expected < diff.std() < 1.5 * expected
    assert np.mean(n[~edges & (c < cfg.max_range)] == 0) < 0.05
    assert np.all(n[c > cfg.max_range] == 0)


@pytest.mark.parametrize("kind,frames", [("loop", 300), ("loop", 1800), ("sweep", 300), ("loop", 7)])
def test_camera_paths_are_smooth_slow_and_loops_close(kind, frames):
    cfg = TrajectoryConfig()
    center = np.array([0.0, 0.3, 0.0])
    poses = camera_path(kind, frames, 30.0, cfg, center, np.random.default_rng(0))
    lin, ang = path_speeds(poses, 30.0)
    assert lin.max() <= cfg.max_speed + 1e-9
    assert np.degrees(ang.max()) <= cfg.max_angular_speed_deg + 1e-9
    if frames >= 300:
        assert lin.mean() > 0.5 * cfg.speed  # it does move
    R = poses[:, :3, :3]
    assert np.allclose(np.einsum("nji,njk->nik", R, R), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(R), 1.0)
    if kind == "loop":
        assert np.allclose(poses[0], poses[-1], atol=1e-9)
    # the cluster centre stays in front of the camera and inside the image
    T_cw = np.linalg.inv(poses)
    pc = np.einsum("nij,j->ni", T_cw[:, :3, :3], center + [0, 0, cfg.look_height]) + T_cw[:, :3, 3]
    u = 525.0 * pc[:, 0] / pc[:, 2] + 319.5
    v = 525.0 * pc[:, 1] / pc[:, 2] + 239.5
    assert np.all(pc[:, 2] > 1.0) and np.all((u > 100) & (u < 540) & (v > 80) & (v < 400))


def test_objects_are_large_enough_for_segmentation():
    seq = SyntheticSequence("multi", frames=300, seed=0, **SMALL)
    for i in (0, 150, 299):
        heights = [b["height"] / 120 for b in seq[i].extras["boxes"]]
        assert len(heights) >= 5
        assert 0.1 <= np.median(heights) <= 0.5
        assert max(heights) >= 0.3


def test_loop_presets_return_to_the_start_pose():
    for preset in ("single", "multi", "moving"):
        seq = SyntheticSequence(preset, frames=300, seed=5, **SMALL)
        assert PRESETS[preset].trajectory == "loop"
        assert np.allclose(seq.poses[0], seq.poses[-1], atol=1e-9)
        assert np.max(np.linalg.norm(seq.poses[:, :3, 3] - seq.poses[0, :3, 3], axis=1)) > 0.3  # a real loop
        a, b = seq[0], seq[299]
        assert np.array_equal(a.extras["class_mask"], b.extras["class_mask"]) or preset == "moving"


def test_ground_truth_reader_names_the_bad_line(tmp_path):
    seq = SyntheticSequence("single", frames=2, seed=0, **SMALL)
    out = write_sequence(seq, tmp_path / "s")
    lines = (out / "gt" / "boxes.jsonl").read_text().splitlines()
    (out / "gt" / "boxes.jsonl").write_text(lines[0] + "\n{not json\n")
    with pytest.raises(ValueError, match=r"boxes.jsonl:2"):
        GroundTruthLabels(out)
    (out / "gt" / "boxes.jsonl").write_text("\n".join(lines) + "\n")
    (out / "labels" / "class" / "000001.png").unlink()
    gt = GroundTruthLabels(out)
    with pytest.raises(FileNotFoundError, match="000001.png"):
        gt.class_mask(1)


@pytest.mark.parametrize("preset", ["multi", "moving"])
def test_unoccluded_counts_match_brute_force_on_every_object(preset):
    # the renderer casts visibility rays only inside each object's projected 3D box hull and in
    # front of its far side; the object alone, tested over the whole image, must give the same count
    seq = SyntheticSequence(preset, frames=60, seed=2, **SMALL)
    checked = 0
    for i in (0, 30, 59):
        f = seq[i]
        rays = seq.renderer.rays(f.gt_pose)
        for b in f.extras["boxes"]:
            if b["instance_id"] in f.extras["object_poses"]:  # the obstacle's scene is in its own frame
                rays = _transform_rays(rays, np.linalg.inv(f.extras["object_poses"][b["instance_id"]]))
            alone = seq.renderer._object_scenes[b["instance_id"]].test_occlusions(
                o3c.Tensor.from_numpy(np.ascontiguousarray(rays, np.float32))).numpy()
            assert int(alone.sum()) == b["unoccluded_pixels"]
            assert b["visible_pixels"] <= b["unoccluded_pixels"]
            rays = seq.renderer.rays(f.gt_pose)
            checked += 1
    assert checked >= 6


def test_parallel_strips_give_the_same_frames_as_one_thread():
    one = SyntheticConfig()
    one.threads = 1
    a = SyntheticSequence("moving", frames=20, seed=1, config=one, **SMALL)
    b = SyntheticSequence("moving", frames=20, seed=1, **SMALL)
    for i in (3, 17):
        assert _frames_equal(a[i], b[i])


def test_wrapped_texture_reads_equal_a_periodic_tile():
    from objectfusion.synthetic.texture import ProceduralTexture

    seq = SyntheticSequence("single", frames=2, seed=0, **SMALL)
    tex = seq.renderer.texture
    assert isinstance(tex, ProceduralTexture)
    rng = np.random.default_rng(0)
    u = rng.uniform(-3000, 3000, (40, 50)).astype(np.float32)
    v = rng.uniform(-3000, 3000, (40, 50)).astype(np.float32)
    got = tex._sample(tex._fine_padded, u.copy(), v.copy())
    ref = cv2.remap(tex.fine, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    assert np.allclose(got, ref, atol=2e-3)
    # and by hand: texel centres read back the tile exactly, one period away in both directions
    iu, iv = rng.integers(0, tex.size, 100), rng.integers(0, tex.size, 100)
    shifted = tex._sample(tex._fine_padded, (iu + 3.0 * tex.size).astype(np.float32)[None],
                          (iv - 2.0 * tex.size).astype(np.float32)[None])
    assert np.allclose(shifted[0], tex.fine[iv, iu], atol=1e-6)


def test_colour_noise_pool_has_configured_sigma_and_saturates():
    from objectfusion.synthetic.noise import QuantisedGaussianPool, noisy_color

    pool = QuantisedGaussianPool(np.random.default_rng(0), 300_000, 1.5)
    assert pool.samples.dtype == np.int8
    assert pool.samples.std() == pytest.approx(np.sqrt(1.5**2 + 1 / 12), rel=0.03)  # rounding adds 1/12 level^2
    assert abs(pool.samples.mean()) < 0.01
    color = np.full((100, 100, 3), 128, np.uint8)
    color[:50] = 0
    color[50:60] = 255
    out = noisy_color(color, 1.5, np.random.default_rng(1), pool)
    assert out.dtype == np.uint8
    d = out[60:].astype(int) - 128
    assert d.std() == pytest.approx(np.sqrt(1.5**2 + 1 / 12), rel=0.1)
    assert out[:50].min() == 0 and (out[:50] > 0).any()  # clipped at 0, not wrapped to 255
    assert out[50:60].max() == 255 and (out[50:60] < 255).any()
    with pytest.raises(ValueError, match="sigma"):
        noisy_color(color, 2.0, np.random.default_rng(1), pool)
