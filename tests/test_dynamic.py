"""Dynamic scenes (issue 12): motion mask, class-prior mask, free-space removal of stable surfels."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d.core as o3c
import pytest
import torch

from surfels import SLAMConfig, SurfelSLAM
from surfels.config import FusionConfig, MapConfig
from surfels.free_space import stable_free_space_mask
from surfels.map import SurfelMap
from surfels.preprocess import MeasurementBuilder
from objectfusion.dynamic import ClassPriorConfig, ClassPriorMasker, DynamicTracks, class_prior_mask
from tests.dynamic_scene import INTR, room_frames


def _run(frames, masked: bool, coarse_check: bool = True) -> tuple[SurfelSLAM, list[float]]:
    cfg = SLAMConfig()
    cfg.initial_pose = "ground_truth"
    cfg.motion_mask.enabled = masked
    cfg.motion_mask.coarse_check = coarse_check
    slam = SurfelSLAM(cfg, INTR)
    share = []
    for f in frames:
        r = slam.step(f)
        assert r.tracking_ok, (f.index, r.reason)
        share.append(0.0 if slam.dynamic_mask is None else float(slam.dynamic_mask.mean()))
    return slam, share


def _ghosts(slam: SurfelSLAM, static_scene) -> int:
    """Surfels more than 3 cm from every static surface."""
    pos = slam.map.position.numpy().astype(np.float32)
    return int((static_scene.compute_distance(o3c.Tensor(pos)).numpy() > 0.03).sum())


def _max_error(slam: SurfelSLAM, frames) -> float:
    _, P = slam.trajectory()
    return float(np.linalg.norm(P[:, :3, 3] - np.stack([f.gt_pose for f in frames])[:, :3, 3], axis=1).max())


def test_a_moving_box_is_masked_and_leaves_no_surfels():
    frames, _, static, _ = room_frames(40, box_speed=0.03, camera_moves=True)
    plain, _ = _run(frames, masked=False)
    slam, share = _run(frames, masked=True)
    smear = _ghosts(plain, static)
    assert smear > 300  # without the mask the box smears into the map
    assert _ghosts(slam, static) <= 0.06 * smear  # with it, only its first unconfirmed frames' surfels may remain
    # the box covers ~10 % of the view: once confirmed it is masked in every frame
    assert min(share[5:]) > 0.05
    assert _max_error(slam, frames) < 0.003
    # the quarter-size early-out never changes the mask: the full test on every frame gives the same
    _, share_full = _run(frames, masked=True, coarse_check=False)
    assert share_full == share


def test_a_static_sequence_keeps_the_motion_mask_empty():
    frames, _, static, _ = room_frames(40, box_speed=None, camera_moves=True)
    slam, share = _run(frames, masked=True)
    assert max(share) < 0.002
    # nothing moves: after the first frames the full test is skipped
    assert slam._masker.skipped >= 30
    assert _ghosts(slam, static) == 0
    assert _max_error(slam, frames) < 0.003


@dataclass
class _Box:
    x_left: float
    y_top: float
    width: float
    height: float
    label: str
    score: float = 0.9


def test_class_prior_mask_follows_the_configured_classes_and_the_objects_depth():
    depth = np.full((120, 160), 3.0, np.float32)
    depth[30:100, 40:70] = 1.5  # a person 1.5 m away in front of a wall at 3 m
    depth[40:90, 100:130] = 2.0  # a chair
    boxes = [_Box(30, 20, 50, 90, "person"), _Box(95, 35, 40, 60, "chair")]
    cfg = ClassPriorConfig()
    m = class_prior_mask(boxes, depth, cfg)
    person = np.zeros_like(m)
    person[30:100, 40:70] = True
    assert np.array_equal(m, person)  # the person's pixels, not the wall inside its box; not the chair
    cfg2 = ClassPriorConfig(classes=("chair",))
    chair = np.zeros_like(m)
    chair[40:90, 100:130] = True
    assert np.array_equal(class_prior_mask(boxes, depth, cfg2), chair)
    assert not class_prior_mask([_Box(30, 20, 50, 90, "person", score=0.1)], depth, cfg).any()
    # kept between detections, grown, and dropped after hold_frames
    keeper = ClassPriorMasker(cfg)
    keeper.update_boxes(boxes, 10)
    assert np.array_equal(keeper.mask(depth, 10), person)
    assert keeper.mask(depth, 10 + cfg.hold_frames + 1) is None
    assert ClassPriorMasker(ClassPriorConfig(enabled=False)).mask(depth, 0) is None


def test_the_objects_depth_is_the_mode_its_box_contains_not_an_occluder_in_front():
    # A seated person 2.0 m away behind a monitor at 1.3 m (which hides the lower 40 % of the
    # person's box and runs on past its right and bottom sides), a wall at 2.6 m behind both (the
    # TUM sample's case): the nearest depth mode is the monitor, the one the box contains is the
    # person.
    from objectfusion.dynamic import box_position
    from surfels.camera import Intrinsics

    depth = np.full((120, 160), 2.6, np.float32)
    depth[20:90, 50:90] = 2.0
    depth[62:120, 45:160] = 1.3
    box = _Box(50, 20, 40, 70, "person")
    cfg = ClassPriorConfig()
    m = class_prior_mask([box], depth, cfg)
    person = np.zeros_like(m)
    person[20:62, 50:90] = True
    assert np.array_equal(m, person)
    K = Intrinsics(width=160, height=120, fx=100.0, fy=100.0, cx=80.0, cy=60.0)
    p = box_position(box, depth, np.eye(4), K, cfg)
    assert abs(p[2] - 2.0) < 1e-6
    # without an occluder the nearest large mode is still the object (the person in front of a wall)
    depth2 = np.full((120, 160), 2.6, np.float32)
    depth2[20:90, 50:90] = 2.0
    assert abs(box_position(box, depth2, np.eye(4), K, cfg)[2] - 2.0) < 1e-6


def test_free_space_removal_deletes_the_stable_surfels_of_a_moved_object():
    fusion, map_cfg = FusionConfig(), MapConfig()
    K = INTR
    builder = MeasurementBuilder(K, fusion)
    m = SurfelMap(1024)
    # a stable 0.4 m box at 1.5 m (an object: its near face and, 10 cm behind, its far face, seen
    # earlier from behind and never the nearest surfel of its pixels) and a stable wall at 3 m
    ys, xs = np.meshgrid(np.linspace(-0.2, 0.2, 20), np.linspace(-0.2, 0.2, 20), indexing="ij")
    near = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 1.5)], 1)
    obj = np.concatenate([near, near + [0.0, 0.0, 0.1]])
    ys, xs = np.meshgrid(np.linspace(-1.5, 1.5, 40), np.linspace(-1.5, 1.5, 40), indexing="ij")
    wall = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 3.0)], 1)
    pts = torch.tensor(np.concatenate([obj, wall]), dtype=torch.float32)
    n = len(pts)
    normal = torch.tensor([[0.0, 0.0, -1.0]]).expand(n, 3)
    m.append(pts, normal, torch.full((n, 3), 0.5), torch.full((n,), 0.02), torch.full((n,), 20.0), t0=0)
    is_obj = torch.arange(n) < len(obj)
    T = np.eye(4)
    # the live depth: the object is gone, the wall is seen behind where it was
    gone = np.full((K.height, K.width), 3.0, np.float32)
    color = np.full((K.height, K.width, 3), 128, np.uint8)
    meas = builder.build(gone, color)
    for frame in range(1, 5):
        drop = stable_free_space_mask(m, K, meas, T, frame, fusion, map_cfg, frames=5)
        assert not drop.any()  # not before 5 frames have seen through it
    drop = stable_free_space_mask(m, K, meas, T, 5, fusion, map_cfg, frames=5)
    assert drop[is_obj].all() and not drop[~is_obj].any()  # both faces go, the wall stays
    # an object that is still there is kept: the live depth shows it
    still = np.full((K.height, K.width), 3.0, np.float32)
    u = K.fx * obj[:, 0] / 1.5 + K.cx
    v = K.fy * obj[:, 1] / 1.5 + K.cy
    still[int(v.min()) - 1: int(v.max()) + 2, int(u.min()) - 1: int(u.max()) + 2] = 1.5  # its far face is behind
    meas2 = builder.build(still, color)
    m.field("free_space_violations").zero_()
    for frame in range(6, 14):
        assert not stable_free_space_mask(m, K, meas2, T, frame, fusion, map_cfg, frames=5).any()


def test_dynamic_tracks_give_a_world_path_and_only_dynamic_classes():
    from surfels.camera import Intrinsics

    K = Intrinsics(160, 120, 100.0, 100.0, 79.5, 59.5)
    depth = np.full((120, 160), 3.0, np.float32)
    depth[30:100, 60:80] = 1.5
    T = np.eye(4)
    T[:3, 3] = (1.0, 2.0, 0.5)

    @dataclass
    class _Fused(_Box):
        target_id: int = 7
        class_id: int = 0
        in_view: bool = True

    tracks = DynamicTracks(ClassPriorConfig(min_path_detections=1))
    recs = tracks.update([_Fused(50, 20, 40, 90, "person"), _Fused(0, 0, 20, 20, "chair", target_id=3, class_id=56)],
                         depth, T, K, frame=4, timestamp=0.2)
    assert [r["target_id"] for r in recs] == [7]
    # the person's pixels: columns 60..79, rows 30..99 at 1.5 m -> camera-frame median x, y
    x = (69.5 - 79.5) / 100.0 * 1.5
    y = (64.5 - 59.5) / 100.0 * 1.5
    assert np.allclose(recs[0]["position_w"], [1.0 + x, 2.0 + y, 2.0], atol=0.02)
    obj = tracks.records()
    assert len(obj) == 1 and obj[0]["dynamic"] and obj[0]["path"][0][:2] == [0.2, 4]


def test_one_person_split_into_targets_keeps_one_path_and_two_people_keep_two():
    from surfels.camera import Intrinsics

    K = Intrinsics(160, 120, 100.0, 100.0, 79.5, 59.5)
    T = np.eye(4)

    @dataclass
    class _Fused(_Box):
        target_id: int = 7
        class_id: int = 0
        in_view: bool = True

    def scene(*columns):
        """Depth with a person 1.5 m away at each column range (a wall at 3 m behind)."""
        d = np.full((120, 160), 3.0, np.float32)
        for c0 in columns:
            d[30:100, c0: c0 + 20] = 1.5
        return d

    tracks = DynamicTracks(ClassPriorConfig())
    # a person sits still (columns 20..39, x = -0.69 m); another stands 1.8 m to the right
    tracks.update([_Fused(10, 20, 40, 90, "person", target_id=7), _Fused(130, 20, 30, 90, "person", target_id=8)],
                  scene(20, 140), T, K, frame=0, timestamp=0.0)
    # the target map loses the sitting person and starts target 9 on it; the other is missed
    recs = tracks.update([_Fused(12, 20, 40, 90, "person", target_id=9)], scene(22), T, K, frame=8, timestamp=1.0)
    assert recs[0]["path_id"] == 7
    # both again, the standing one as a new target 10 near where 8 was: joins 8's path
    tracks.update([_Fused(12, 20, 40, 90, "person", target_id=9), _Fused(128, 20, 30, 90, "person", target_id=10)],
                  scene(22, 138), T, K, frame=16, timestamp=2.0)
    paths = {r["id"]: r for r in tracks.records()}
    assert sorted(paths) == [7, 8]
    assert paths[7]["target_ids"] == [7, 9] and len(paths[7]["path"]) == 3
    assert paths[8]["target_ids"] == [8, 10] and len(paths[8]["path"]) == 2
    # a person seen again after a gap longer than track_gap_s is a new path
    late = 2.0 + ClassPriorConfig().track_gap_s + 1.0
    recs = tracks.update([_Fused(12, 20, 40, 90, "person", target_id=11)], scene(22), T, K, frame=200, timestamp=late)
    assert recs[0]["path_id"] == 11
    assert len(tracks.records()) == 2  # a path of one detection is not listed (min_path_detections)
    # a second box of the same person inside the first (their head), lower-scored: one detection
    recs = tracks.update([_Fused(12, 20, 40, 90, "person", target_id=11),
                          _Fused(20, 25, 20, 25, "person", score=0.6, target_id=12)], scene(22), T, K, frame=208,
                         timestamp=late + 0.3)
    assert [r["path_id"] for r in recs] == [11] and len(tracks.records()) == 3
    # checkpoints keep the target-to-path map
    again = DynamicTracks(ClassPriorConfig())
    again.load_state_dict(tracks.state_dict())
    assert again.records() == tracks.records()


def test_pixels_of_a_moving_object_label_nothing_and_its_pixels_are_painted_into_the_segmentation():
    from objectfusion.dynamic.labelling_view import hide_dynamic_pixels, paint_dynamic_objects
    from objectfusion.labelling.analytic_scene import AnalyticBox, look_at, raycast_view
    from objectfusion.labelling.config import LabellingConfig, SegmentationConfig
    from objectfusion.labelling.label_fusion import LabelState
    from objectfusion.labelling.labeller import LabelBox, SemanticLabeller
    from objectfusion.labelling.segmentation import segment_render
    from surfels.camera import Intrinsics

    K = Intrinsics(320, 240, 262.5, 262.5, 159.5, 119.5)
    objects = [AnalyticBox((-0.35, -0.1, 0.0), (-0.15, 0.1, 0.30), 41, 1),  # cup
               AnalyticBox((0.25, -0.15, 0.0), (0.40, 0.0, 0.22), 39, 3)]  # bottle
    view = raycast_view(K, look_at((0.0, -1.0, 0.9), (0.0, 0.05, 0.1)), objects, wall_y=0.8)
    boxes = [LabelBox(x0, y0, x1, y1, c, 0.9, t) for (x0, y0, x1, y1, c, t) in view.boxes]
    # a person (not in the map) stood in front of the cup when the frame was taken
    person = view.instance_mask == 1
    for hidden in (False, True):
        state = LabelState.empty(len(view.points))
        index = torch.from_numpy(view.index)
        if hidden:
            index = hide_dynamic_pixels(index, person)
        SemanticLabeller(LabellingConfig()).update(state, None, index, view.vertex, boxes)
        cls, _ = segment_render(view.index, state, SegmentationConfig())
        cup_labelled = float((cls[person] == 42).mean())
        assert (cup_labelled < 0.01) if hidden else (cup_labelled > 0.9)
        assert ((cls == 40) & (view.instance_mask == 3)).sum() > 0.9 * (view.instance_mask == 3).sum()  # bottle either way
    assert hide_dynamic_pixels(index, None) is index
    with pytest.raises(ValueError, match="labelling render"):
        hide_dynamic_pixels(index, np.ones((10, 10), bool))

    # the frame's segmentation shows the person's depth-refined pixels, not the wall behind them
    depth = np.full((120, 160), 3.0, np.float32)
    depth[30:100, 40:70] = 1.5
    cls = np.full((120, 160), 61, np.uint8)
    inst = np.full((120, 160), 5, np.int32)

    @dataclass
    class _Fused(_Box):
        class_id: int = 0

    paint_dynamic_objects(cls, inst, [_Fused(30, 20, 50, 90, "person")], depth, ClassPriorConfig(), [12])
    person_px = np.zeros((120, 160), bool)
    person_px[30:100, 40:70] = True
    assert np.array_equal(cls == 1, person_px) and np.array_equal(inst == 12, person_px)
    assert (cls[~person_px] == 61).all() and (inst[~person_px] == 5).all()


def test_a_box_over_the_dynamic_mask_is_a_moving_object():
    from objectfusion.dynamic.labelling_view import over_moving_pixels

    dyn = np.zeros((60, 80), bool)  # the fusion resolution: half the frame's 160x120
    dyn[10:40, 10:30] = True  # a chair being pushed, frame pixels x 20..59, y 20..79
    chair = _Box(16, 16, 48, 68, "chair")  # around it, with a margin of background
    assert over_moving_pixels(chair, dyn, 0.5, 0.5, 0.5)
    assert not over_moving_pixels(_Box(100, 20, 40, 60, "chair"), dyn, 0.5, 0.5, 0.5)  # a static chair beside it
    # half of the core covered: counts at min_share 0.5, not at 0.6; 0 switches the rule off
    half = _Box(40, 20, 40, 60, "chair")  # core x 50..70 -> fusion 25..35, 5 of 10 columns moving
    assert over_moving_pixels(half, dyn, 0.5, 0.5, 0.5) and not over_moving_pixels(half, dyn, 0.5, 0.5, 0.6)
    assert not over_moving_pixels(chair, dyn, 0.5, 0.5, 0.0) and not over_moving_pixels(chair, None, 0.5, 0.5, 0.5)


def test_a_region_that_stops_in_front_of_unmapped_space_stays_masked_until_released():
    # A box 1.5 m away slides across a wall 3 m away, then stops where the map never saw the wall
    # behind it (no stable model surface there): nothing explains it as unexplained or moving any
    # more, yet it is the same object; it stays masked (persistence) until it has not moved for
    # release_frames frames, then it is released (it stopped: it becomes part of the static map).
    from surfels.motion_mask import MotionMaskConfig, MotionMasker

    cfg = MotionMaskConfig()
    masker = MotionMasker(INTR, cfg)
    h, w = INTR.height, INTR.width
    normal = np.zeros((h, w, 3), np.float32)
    normal[..., 2] = -1.0
    wall = np.full((h, w), 3.0, np.float32)
    T = np.eye(4)
    moves, stop_x = 8, 40 + 3 * 7
    unmapped = wall.copy()
    unmapped[35:75, stop_x - 5: stop_x + 35] = 0.0  # no stable surfel behind where it stops
    covered = []
    end = moves + cfg.history_frames + cfg.release_frames  # motion is measured history_frames back
    for i in range(end + 4):
        x = 40 + 3 * min(i, moves - 1)
        depth = wall.copy()
        depth[40:70, x: x + 25] = 1.5
        model = wall if i < moves else unmapped
        mask = masker.update(depth, normal, depth > 0, T, model, np.ones((h, w), bool), T, INTR)
        box = np.zeros((h, w), bool)
        box[40:70, x: x + 25] = True
        covered.append(mask[box].mean())
        assert not (mask & ~cv2_dilate(box, cfg.dilate_px)).any()
    assert min(covered[cfg.confirm_frames: moves + cfg.release_frames - 1]) > 0.95  # masked while it pauses
    assert max(covered[end:]) == 0.0  # released once it has not moved for release_frames


def cv2_dilate(m: np.ndarray, r: int) -> np.ndarray:
    import cv2

    return cv2.dilate(m.view(np.uint8), np.ones((2 * r + 1,) * 2, np.uint8)).view(bool)


def _box_on_wall(tx: float, gaps: bool = False) -> np.ndarray:
    """Depth (INTR, metres) of a camera at x = tx looking down +z at a 0.5 x 0.4 m box face 1.5 m
    away in front of a wall 3 m away; gaps: a point render's holes in the box (every other pixel of
    every other row shows the wall behind it)."""
    h, w = INTR.height, INTR.width
    x = (np.arange(w) - INTR.cx) / INTR.fx * 1.5 + tx
    y = (np.arange(h) - INTR.cy) / INTR.fy * 1.5
    box = (np.abs(y)[:, None] <= 0.2) & (np.abs(x)[None, :] <= 0.25)
    if gaps:
        box[::2, ::2] = False
    return np.where(box, 1.5, 3.0).astype(np.float32)


def test_a_static_box_seen_through_a_gappy_model_render_and_past_its_edges_is_not_moving():
    # Nothing moves; the camera slides sideways 4 mm per frame (the box's edges move 0.35 pixel
    # per frame against the wall's 0.17, so nearest-pixel lookups at its edges land on the wall or
    # the box by rounding), and the stable model render has a point render's holes in the box
    # face, through which the wall shows. The point lookups of the old rule took both for motion
    # evidence and masked the box; compared with the neighbourhood around where a point lands,
    # neither is evidence and the mask stays empty.
    from surfels.motion_mask import MotionMaskConfig, MotionMasker

    h, w = INTR.height, INTR.width
    normal = np.zeros((h, w, 3), np.float32)
    normal[..., 2] = -1.0

    def masked(cfg: MotionMaskConfig) -> list[float]:
        masker = MotionMasker(INTR, cfg)
        share = []
        for i in range(30):
            T = np.eye(4)
            T[0, 3] = 0.004 * i
            depth = _box_on_wall(T[0, 3])
            share.append(masker.update(depth, normal, depth > 0, T, _box_on_wall(T[0, 3], gaps=True),
                                       np.ones((h, w), bool), T, INTR).mean())
        return share

    assert max(masked(MotionMaskConfig())) == 0.0
    assert max(masked(MotionMaskConfig(evidence_px=0))) > 0.05  # one-pixel lookups: the box is "dynamic"


def test_moving_pixels_in_front_of_unmapped_space_join_the_region_through_smooth_depth():
    # A box walks away from the camera (5 cm per frame) in front of a wall 3 m away (so it is
    # never in front of what an older frame saw there); a ramp (a floor
    # seen edge-on) joins its bottom to the wall's without a depth step, so box, ramp and wall are
    # one smooth segment. The map knows the wall stably only left of column 80: the box's left
    # part is in front of it (test 1), its right part is in front of nothing the map knows. All of
    # the box moves (test 2); moving pixels that smooth depth joins to the region are masked too.
    from surfels.motion_mask import MotionMaskConfig, MotionMasker

    h, w = INTR.height, INTR.width
    normal = np.zeros((h, w, 3), np.float32)
    normal[..., 2] = -1.0
    rows, cols = slice(30, 70), slice(60, 100)
    model = np.full((h, w), 3.0, np.float32)
    model[:, 80:] = 0.0  # no stable surfel there

    def frame(i: int) -> np.ndarray:
        zb = 1.5 + 0.05 * i
        depth = np.full((h, w), 3.0, np.float32)
        depth[rows, cols] = zb
        ramp = np.linspace(zb, 3.0, 42, dtype=np.float32)[1:-1]  # rows 70..109
        depth[70:110, cols] = ramp[:, None]
        return depth

    def right_part_covered(cfg: MotionMaskConfig) -> float:
        masker = MotionMasker(INTR, cfg)
        T = np.eye(4)
        for i in range(12):
            depth = frame(i)
            mask = masker.update(depth, normal, depth > 0, T, model, np.ones((h, w), bool), T, INTR)
        assert mask[rows, 60:80].mean() > 0.95  # the part in front of the known wall
        assert not mask[:, :50].any() and not mask[:, 110:].any()  # the wall stays out
        return float(mask[rows, 80:100].mean())

    assert right_part_covered(MotionMaskConfig()) > 0.95
    assert right_part_covered(MotionMaskConfig(grow_moving=False)) < 0.5
