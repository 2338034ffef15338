"""The 'walking' preset (issue 12): a person crossing close in front of the camera, a pulled chair."""

from __future__ import annotations

import numpy as np

from objectfusion.synthetic import SyntheticSequence

SMALL = dict(width=160, height=120)


def test_walking_person_covers_the_view_close_to_the_camera_and_pulls_the_chair():
    seq = SyntheticSequence("walking", frames=300, seed=0, noise=False, **SMALL)
    movers = {o.class_name: o for o in seq.objects if o.moving}
    assert set(movers) == {"person", "chair"}
    pid, cid = movers["person"].instance_id, movers["chair"].instance_id
    ev = seq.walk_events
    # during the crossing the figure comes within 1.5 m of the camera and covers a large part of the view
    best, near_frames = 0.0, 0
    for i in range(int(ev["pass_start"] * 30), int(ev["pass_end"] * 30), 3):
        frac = float((seq.render_view(i).instance_mask == pid).mean())
        dist = np.linalg.norm(seq.poses[i][:2, 3] - seq.obstacle_poses[i][:2, 3])
        best = max(best, frac)
        near_frames += frac > 0.2 and dist < 1.5
    assert best > 0.33
    assert near_frames * 3 >= 24  # about a second at 30 Hz with more than 20 % of the view covered
    # the chair moves by the pull distance, away from the cluster centre, and then stays
    chair = seq.mover_poses[cid]
    assert np.allclose(chair[0], chair[int(ev["pull_start"] * 30) - 1])
    moved = chair[-1, :3, 3] - chair[0, :3, 3]
    assert abs(np.linalg.norm(moved) - 0.4) < 1e-9 and moved[2] == 0.0
    assert np.allclose(chair[-1], chair[int(ev["pull_end"] * 30) + 2])
    # ground truth: the frame's masks and object poses hold both movers
    f = seq[int(ev["pull_end"] * 30) + 5]
    assert set(f.extras["object_poses"]) == {pid, cid}
    assert np.allclose(f.extras["object_poses"][cid], chair[-1])
    objs = {o.instance_id: o for o in seq.objects_at(len(seq) - 1)}
    assert np.allclose(objs[cid].center - seq.objects[cid - 1].center, moved)


def test_walking_is_multi_with_a_person_same_camera_path_and_layout():
    walk = SyntheticSequence("walking", frames=40, seed=3, noise=False, **SMALL)
    multi = SyntheticSequence("multi", frames=40, seed=3, noise=False, **SMALL)
    assert np.array_equal(walk.poses, multi.poses)
    static = [o.to_dict() for o in multi.objects]
    assert [{**o.to_dict(), "moving": False} for o in walk.objects if o.class_name != "person"] == static
    # before anything moves (the person is behind the camera), the two render the same geometry (the
    # chair's texture is attached to its own frame in 'walking', so its colours differ)
    a, b = walk.render_view(0), multi.render_view(0)
    assert np.allclose(a.depth, b.depth, atol=1e-5) and np.array_equal(a.instance_mask, b.instance_mask)
