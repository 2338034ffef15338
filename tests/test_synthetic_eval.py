"""The evaluation-only generator (objectfusion.synthetic_eval): seeds, determinism, ground truth."""

import cv2
import numpy as np
import pytest

from objectfusion.synthetic.trajectory import path_speeds
from objectfusion.synthetic_eval import EVAL_SEEDS, EvalSequence
from objectfusion.synthetic_eval.texture import tileable_cell_noise


def test_seeds_outside_the_evaluation_range_are_refused():
    with pytest.raises(ValueError, match="9000..9999"):
        EvalSequence("orbit", frames=2, seed=0, width=64, height=48)
    with pytest.raises(ValueError, match="unknown evaluation scene"):
        EvalSequence("loop", frames=2, seed=9000, width=64, height=48)


@pytest.mark.parametrize("scene", ["orbit", "walkby"])
def test_same_seed_same_frames_and_ground_truth_agrees_with_the_image(scene):
    a = EvalSequence(scene, frames=40, seed=EVAL_SEEDS.start, width=160, height=120)
    b = EvalSequence(scene, frames=40, seed=EVAL_SEEDS.start, width=160, height=120)
    fa, fb = a[20], b[20]
    assert np.array_equal(fa.color, fb.color) and np.array_equal(fa.depth, fb.depth)
    names = {o.class_name for o in a.objects}
    # every layout has the desk, a chair, the monitor, the keyboard and a small object
    assert {"dining table", "chair", "tv", "keyboard"} <= names and names & {"mouse", "cup"}
    # each GT box is the bounding rectangle of its instance's pixels
    inst = fa.extras["instance_mask"]
    assert fa.extras["boxes"]
    for bx in fa.extras["boxes"]:
        ys, xs = np.nonzero(inst == bx["instance_id"])
        assert bx["x_left"] == xs.min() and bx["width"] == xs.max() - xs.min() + 1
        assert bx["y_top"] == ys.min() and bx["height"] == ys.max() - ys.min() + 1
    # the camera keeps a hand-held pace
    lin, ang = path_speeds(a.poses, a.fps)
    assert lin.max() <= 0.21 and np.degrees(ang.max()) <= 25.5
    # another seed is another room
    c = EvalSequence(scene, frames=40, seed=EVAL_SEEDS.start + 1, width=160, height=120)
    assert not np.array_equal(c[20].color, fa.color)


def test_cell_noise_tiles_without_a_seam():
    rng = np.random.default_rng(3)
    t = tileable_cell_noise(rng, 128, cells=200)
    assert t.min() == 0.0 and t.max() == 1.0
    # across the wrap the step between neighbours is no larger than inside the tile
    inside = np.abs(np.diff(t, axis=1)).max()
    across = np.abs(t[:, 0] - t[:, -1]).max()
    assert across <= inside + 1e-6


def test_synth_command_writes_an_evaluation_scene(tmp_path):
    from objectfusion.cli import main
    from objectfusion.synthetic import GroundTruthLabels

    out = tmp_path / "eval"
    assert main(["synth", str(out), "--scene", "eval-walkby", "--frames", "3", "-q"]) == 0
    gt = GroundTruthLabels(out)
    assert len(gt.boxes(0)) > 0 and gt.class_mask(2).shape == (480, 640)
    with pytest.raises(SystemExit, match="9000..9999"):
        main(["synth", str(tmp_path / "x"), "--scene", "eval-orbit", "--seed", "5", "-q"])


def test_the_scene_does_not_depend_on_opencvs_thread_count():
    # other parts of a process (the run's thread budget) set cv2's thread count; the frames of
    # a seed must not change with it
    before = cv2.getNumThreads()
    try:
        frames = []
        for n in (1, 2):
            cv2.setNumThreads(n)
            frames.append(EvalSequence("orbit", frames=40, seed=EVAL_SEEDS.start, width=160, height=120)[20])
    finally:
        cv2.setNumThreads(before)
    assert np.array_equal(frames[0].color, frames[1].color) and np.array_equal(frames[0].depth, frames[1].depth)
    rng = np.random.default_rng(5)
    t = tileable_cell_noise(rng, 16, cells=1)
    # one feature point: the texel farthest from it (with wrap-around) is 8 rows and 8 columns away
    r, c = np.unravel_index(np.argmax(t), t.shape)
    p = np.unravel_index(np.argmin(t), t.shape)
    assert {(int(r) - int(p[0])) % 16, (int(c) - int(p[1])) % 16} == {8}
