"""Target geometry from the largest connected piece of its surfels (target_components.py)."""

import numpy as np

from objectfusion.labelling.target_components import main_component_mask


def _grid(lo, hi, step=0.01):
    axes = [np.arange(a, b + 1e-9, step) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def test_far_stray_piece_is_dropped_and_other_targets_untouched():
    chair = _grid((0.0, 0.0, 0.0), (0.4, 0.4, 0.02))          # 41*41*3 surfels, target 1
    stray = _grid((3.0, 0.0, 0.0), (3.1, 0.1, 0.0))           # 11*11 surfels 2.6 m away, target 1
    cup = _grid((0.42, 0.0, 0.0), (0.5, 0.08, 0.0))           # touches the chair, but target 2
    pos = np.concatenate([chair, stray, cup])
    tid = np.r_[np.ones(len(chair) + len(stray), int), np.full(len(cup), 2)]
    keep = main_component_mask(pos, tid, voxel=0.05)
    assert keep[: len(chair)].all()
    assert not keep[len(chair): len(chair) + len(stray)].any()
    assert keep[len(chair) + len(stray):].all()  # a target's only piece stays whole


def test_gap_below_one_voxel_is_bridged_larger_gap_splits():
    a = _grid((0.0, 0.0, 0.0), (0.2, 0.2, 0.0))               # 441 surfels
    near = _grid((0.23, 0.0, 0.0), (0.3, 0.2, 0.0))           # 3 cm gap: same object
    far = _grid((0.5, 0.0, 0.0), (0.55, 0.2, 0.0))            # 20 cm gap: separate
    pos = np.concatenate([a, near, far])
    keep = main_component_mask(pos, np.ones(len(pos), int), voxel=0.05)
    assert keep[: len(a) + len(near)].all()
    assert not keep[len(a) + len(near):].any()


def test_surfels_without_target_are_never_kept():
    pos = np.random.default_rng(0).uniform(0, 1, (50, 3))
    tid = np.r_[np.zeros(25, int), np.full(25, 3)]
    keep = main_component_mask(pos, tid, voxel=2.0)  # one voxel holds everything
    assert not keep[:25].any() and keep[25:].all()


def test_listing_count_scales_with_small_boxes_only():
    from objectfusion.targets.listing import min_listed_surfels
    # mouse 11 x 22 px at 640 wide, map 320 wide: 60.5 map px * 0.25 -> ceil(15.125) = 16
    assert min_listed_surfels(11, 22, 0.5, 20, 0.25, 5) == 16
    assert min_listed_surfels(200, 150, 0.5, 20, 0.25, 5) == 20   # large box: the fixed count
    assert min_listed_surfels(4, 4, 0.5, 20, 0.25, 5) == 5        # tiny box: the floor
    assert min_listed_surfels(11, 22, 0.5, 20, 0.0, 5) == 20      # rule off
