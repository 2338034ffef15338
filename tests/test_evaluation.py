"""ATE / RPE / association / Umeyama, checked against known answers and against the evo package."""

from __future__ import annotations

import numpy as np
import pytest

from surfels.evaluation import associate, ate_rmse, evaluate_trajectories, rpe, umeyama_alignment
from surfels.trajectory import write_tum_trajectory
from surfels.tracking import se3_exp


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def smooth_trajectory(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 4, 4) T_wc poses along a smooth random walk (a few cm and ~1 degree per step)."""
    poses = [se3_exp(rng.normal(size=6))]
    for _ in range(n - 1):
        poses.append(poses[-1] @ se3_exp(np.concatenate([rng.normal(0, 0.02, 3), rng.normal(0, 0.02, 3)])))
    return np.array(poses)


def perturbed(gt: np.ndarray, rng: np.random.Generator, world: np.ndarray) -> np.ndarray:
    """The ground truth with per-pose noise (~1 cm, ~0.5 degree), expressed in another world frame."""
    noisy = np.array([T @ se3_exp(np.concatenate([rng.normal(0, 0.01, 3), rng.normal(0, 0.01, 3)])) for T in gt])
    return world @ noisy


def test_umeyama_recovers_known_rigid_and_similarity_transform():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(50, 3))
    R, t = random_rotation(rng), rng.normal(size=3)
    R_est, t_est, s = umeyama_alignment(src, src @ R.T + t)
    np.testing.assert_allclose(R_est, R, atol=1e-10)
    np.testing.assert_allclose(t_est, t, atol=1e-10)
    assert s == 1.0
    R_est, t_est, s = umeyama_alignment(src, 2.5 * src @ R.T + t, with_scale=True)
    np.testing.assert_allclose(R_est, R, atol=1e-10)
    np.testing.assert_allclose(t_est, t, atol=1e-10)
    assert s == pytest.approx(2.5)
    with pytest.raises(ValueError, match="Nx3"):
        umeyama_alignment(src, src[:, :2])


def test_umeyama_never_returns_a_reflection():
    rng = np.random.default_rng(2)
    src = rng.normal(size=(20, 3))
    dst = src * np.array([1.0, 1.0, -1.0])  # a mirror image: the best rotation is not the mirror
    R, _, _ = umeyama_alignment(src, dst)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_associate_is_one_to_one_and_respects_max_dt():
    t_gt = np.array([0.00, 0.01, 0.02, 0.03, 0.50])
    t_est = np.array([0.004, 0.012, 0.0125, 0.30, 0.49])
    ie, ig = associate(t_est, t_gt, max_dt=0.02)
    # 0.004 -> 0.00; 0.012 -> 0.01 (closer pair wins over 0.0125); 0.0125 -> 0.02; 0.30 unmatched; 0.49 -> 0.50.
    assert ie.tolist() == [0, 1, 2, 4]
    assert ig.tolist() == [0, 1, 2, 4]
    assert len(set(ig.tolist())) == len(ig)


def test_ate_of_a_rigidly_moved_trajectory_is_zero_and_rpe_too():
    rng = np.random.default_rng(3)
    gt = smooth_trajectory(30, rng)
    world = se3_exp(np.array([1.0, -2.0, 0.5, 0.3, -0.4, 1.0]))
    stamps = np.arange(30) * 0.033
    a = ate_rmse(stamps, world @ gt, stamps, gt)
    assert a["ate_rmse_m"] < 1e-9 and a["pairs"] == 30
    np.testing.assert_allclose(np.array(a["alignment"]), np.linalg.inv(world), atol=1e-9)
    r = rpe(stamps, world @ gt, stamps, gt)
    assert r["rpe_trans_rmse_m"] < 1e-9 and r["rpe_rot_rmse_deg"] < 1e-5 and r["rpe_pairs"] == 29


def test_ate_known_answer_for_a_constant_offset_in_the_camera_frame():
    # Every estimated pose is offset by +1 cm along its own camera x axis, the trajectory only
    # translates, so the error vector is the same world vector everywhere: alignment removes it.
    stamps = np.arange(10) * 0.1
    gt = np.array([se3_exp(np.array([0.1 * i, 0.05 * i * i, 0.0, 0, 0, 0])) for i in range(10)])
    est = gt @ se3_exp(np.array([0.01, 0, 0, 0, 0, 0]))
    assert ate_rmse(stamps, est, stamps, gt)["ate_rmse_m"] < 1e-12
    # An error on one pose only: RPE sees it twice (into and out of the pose), 1 cm each.
    est = gt.copy()
    est[5] = est[5] @ se3_exp(np.array([0.0, 0.01, 0, 0, 0, 0]))
    r = rpe(stamps, est, stamps, gt)
    assert r["rpe_trans_rmse_m"] == pytest.approx(np.sqrt(2 * 0.01**2 / 9))


def _evo(stamps_e, poses_e, stamps_g, poses_g):
    from evo.core import metrics, sync
    from evo.core.trajectory import PoseTrajectory3D

    est = PoseTrajectory3D(poses_se3=list(poses_e), timestamps=np.asarray(stamps_e))
    ref = PoseTrajectory3D(poses_se3=list(poses_g), timestamps=np.asarray(stamps_g))
    ref, est = sync.associate_trajectories(ref, est, max_diff=0.02)
    rpe_t = metrics.RPE(metrics.PoseRelation.translation_part, delta=1, delta_unit=metrics.Unit.frames)
    rpe_t.process_data((ref, est))
    rpe_r = metrics.RPE(metrics.PoseRelation.rotation_angle_deg, delta=1, delta_unit=metrics.Unit.frames)
    rpe_r.process_data((ref, est))
    est.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    rmse = metrics.StatisticsType.rmse
    return ape.get_statistic(rmse), rpe_t.get_statistic(rmse), rpe_r.get_statistic(rmse), len(ref.timestamps)


def test_ate_and_rpe_agree_with_evo_on_a_perturbed_trajectory(tmp_path):
    pytest.importorskip("evo")
    rng = np.random.default_rng(4)
    n = 80
    t_gt = np.arange(n) * 0.01  # ground truth at 100 Hz
    gt = smooth_trajectory(n, rng)
    keep = np.arange(0, n, 3)  # the estimate at ~33 Hz, with a few ms of time jitter
    t_est = t_gt[keep] + rng.uniform(-0.003, 0.003, len(keep))
    est = perturbed(gt[keep], rng, se3_exp(np.array([0.5, 0.2, -1.0, 0.2, 0.1, -0.3])))

    ape_evo, rpe_t_evo, rpe_r_evo, pairs_evo = _evo(t_est, est, t_gt, gt)
    write_tum_trajectory(tmp_path / "est.txt", t_est, est)
    write_tum_trajectory(tmp_path / "gt.txt", t_gt, gt)
    ours = evaluate_trajectories(tmp_path / "est.txt", tmp_path / "gt.txt")
    assert set(ours) == {"ate_rmse_m", "rpe_trans_rmse_m", "rpe_rot_rmse_deg", "pairs"}
    assert ours["pairs"] == pairs_evo == len(keep)
    assert ours["ate_rmse_m"] > 0.005  # the perturbation is really there
    assert ours["ate_rmse_m"] == pytest.approx(ape_evo, rel=1e-5)
    assert ours["rpe_trans_rmse_m"] == pytest.approx(rpe_t_evo, rel=1e-5)
    assert ours["rpe_rot_rmse_deg"] == pytest.approx(rpe_r_evo, rel=1e-4)


def test_evaluate_trajectories_without_overlap_names_the_files(tmp_path):
    poses = np.array([np.eye(4)] * 5)
    write_tum_trajectory(tmp_path / "a.txt", np.arange(5.0), poses)
    write_tum_trajectory(tmp_path / "b.txt", np.arange(5.0) + 100.0, poses)
    with pytest.raises(ValueError, match="a.txt.*b.txt.*associate"):
        evaluate_trajectories(tmp_path / "a.txt", tmp_path / "b.txt")
