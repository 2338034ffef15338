"""Trajectory accuracy: absolute trajectory error (ATE) and relative pose error (RPE).

Definitions follow the TUM RGB-D benchmark (Sturm et al. 2012) and the ``evo`` package:

- Association: estimated and ground-truth poses are paired by timestamp, each stamp used at most
  once, closest pairs first, pairs more than ``max_dt`` seconds apart dropped.
- ATE: the estimated positions are aligned to the ground truth by the least-squares rigid SE(3)
  transform (Umeyama 1991, no scale); ATE RMSE is the RMSE of the remaining position differences.
- RPE over delta = 1 (consecutive associated pairs): ``E_i = inv(inv(Q_i) Q_i+1) inv(P_i) P_i+1``
  for ground truth Q and estimate P; RMSE of ``|trans(E_i)|`` (metres) and of ``angle(E_i)`` (degrees).
  RPE needs no alignment (it is invariant to a rigid change of the estimate's world frame).

All poses are 4x4 camera-to-world ``T_wc`` in metres.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from surfels.trajectory import read_tum_trajectory


def associate(t_est: np.ndarray, t_gt: np.ndarray, max_dt: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Pair timestamps (seconds) one-to-one, closest pairs first, |dt| <= max_dt.

    Returns (i_est, i_gt): index arrays into ``t_est`` and ``t_gt``, ordered by ``t_est``.
    """
    t_est = np.asarray(t_est, dtype=np.float64).reshape(-1)
    t_gt = np.asarray(t_gt, dtype=np.float64).reshape(-1)
    if t_est.size == 0 or t_gt.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    order = np.argsort(t_gt, kind="stable")
    sorted_gt = t_gt[order]
    # Candidate partners of every estimate: its two neighbours in the sorted ground truth.
    pos = np.searchsorted(sorted_gt, t_est)
    cand_e, cand_g = [], []
    for offset in (-1, 0):
        j = np.clip(pos + offset, 0, len(sorted_gt) - 1)
        cand_e.append(np.arange(len(t_est)))
        cand_g.append(order[j])
    ce = np.concatenate(cand_e)
    cg = np.concatenate(cand_g)
    dt = np.abs(t_est[ce] - t_gt[cg])
    keep = dt <= max_dt
    ce, cg, dt = ce[keep], cg[keep], dt[keep]
    used_e = np.zeros(len(t_est), dtype=bool)
    used_g = np.zeros(len(t_gt), dtype=bool)
    out_e, out_g = [], []
    for k in np.argsort(dt, kind="stable"):
        e, g = ce[k], cg[k]
        if not used_e[e] and not used_g[g]:
            used_e[e] = used_g[g] = True
            out_e.append(e)
            out_g.append(g)
    out_e = np.array(out_e, dtype=np.int64)
    out_g = np.array(out_g, dtype=np.int64)
    s = np.argsort(out_e, kind="stable")
    return out_e[s], out_g[s]


def umeyama_alignment(src: np.ndarray, dst: np.ndarray, with_scale: bool = False) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity (or rigid) transform taking Nx3 ``src`` onto Nx3 ``dst``.

    Returns (R 3x3, t 3, s) minimising sum |dst_i - (s R src_i + t)|^2 (Umeyama 1991); s = 1 unless
    ``with_scale``. Needs N >= 3 non-collinear points for a unique rotation.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"umeyama_alignment: src and dst must both be Nx3, got {src.shape} and {dst.shape}")
    if src.shape[0] < 3:
        raise ValueError(f"umeyama_alignment: need at least 3 point pairs, got {src.shape[0]}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / src.shape[0]
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / (xs**2).sum(1).mean()) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return R, t, s


def _rmse(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else float("nan")


def ate_rmse(
    est_stamps: np.ndarray,
    est_poses: np.ndarray,
    gt_stamps: np.ndarray,
    gt_poses: np.ndarray,
    max_dt: float = 0.02,
    with_scale: bool = False,
) -> dict:
    """Absolute trajectory error after rigid (or similarity) alignment of the estimate to the ground truth.

    Returns dict(ate_rmse_m, ate_mean_m, ate_median_m, ate_max_m, pairs, alignment (4x4 list), scale).
    Raises ValueError when fewer than 3 poses associate.
    """
    ie, ig = associate(est_stamps, gt_stamps, max_dt)
    if len(ie) < 3:
        raise ValueError(f"ate_rmse: only {len(ie)} poses associate within {max_dt} s (need >= 3)")
    pe = np.asarray(est_poses)[ie, :3, 3]
    pg = np.asarray(gt_poses)[ig, :3, 3]
    R, t, s = umeyama_alignment(pe, pg, with_scale)
    err = np.linalg.norm(pg - (s * pe @ R.T + t), axis=1)
    A = np.eye(4)
    A[:3, :3] = s * R
    A[:3, 3] = t
    return {
        "ate_rmse_m": _rmse(err),
        "ate_mean_m": float(err.mean()),
        "ate_median_m": float(np.median(err)),
        "ate_max_m": float(err.max()),
        "pairs": int(len(ie)),
        "alignment": A.tolist(),
        "scale": s,
    }


def _relative_angle_deg(R: np.ndarray) -> np.ndarray:
    """Rotation angles (degrees) of a stack of 3x3 rotations."""
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def rpe(
    est_stamps: np.ndarray,
    est_poses: np.ndarray,
    gt_stamps: np.ndarray,
    gt_poses: np.ndarray,
    max_dt: float = 0.02,
    delta: int = 1,
) -> dict:
    """Relative pose error over ``delta`` associated frames (TUM / evo definition, no alignment).

    Returns dict(rpe_trans_rmse_m, rpe_rot_rmse_deg, rpe_trans_mean_m, rpe_rot_mean_deg, rpe_pairs).
    """
    if delta < 1:
        raise ValueError(f"rpe: delta must be >= 1 frame, got {delta}")
    ie, ig = associate(est_stamps, gt_stamps, max_dt)
    if len(ie) <= delta:
        raise ValueError(f"rpe: only {len(ie)} poses associate within {max_dt} s (need > delta = {delta})")
    P = np.asarray(est_poses, dtype=np.float64)[ie]
    Q = np.asarray(gt_poses, dtype=np.float64)[ig]
    P_rel = np.linalg.inv(P[:-delta]) @ P[delta:]
    Q_rel = np.linalg.inv(Q[:-delta]) @ Q[delta:]
    E = np.linalg.inv(Q_rel) @ P_rel
    te = np.linalg.norm(E[:, :3, 3], axis=1)
    re = _relative_angle_deg(E[:, :3, :3])
    return {
        "rpe_trans_rmse_m": _rmse(te),
        "rpe_rot_rmse_deg": _rmse(re),
        "rpe_trans_mean_m": float(te.mean()),
        "rpe_rot_mean_deg": float(re.mean()),
        "rpe_pairs": int(len(te)),
    }


def evaluate_poses(
    est_stamps: np.ndarray, est_poses: np.ndarray, gt_stamps: np.ndarray, gt_poses: np.ndarray, max_dt: float = 0.02
) -> dict:
    """ATE and RPE (delta 1 frame) in one dict with the keys of :func:`evaluate_trajectories`."""
    a = ate_rmse(est_stamps, est_poses, gt_stamps, gt_poses, max_dt)
    r = rpe(est_stamps, est_poses, gt_stamps, gt_poses, max_dt)
    return {
        "ate_rmse_m": a["ate_rmse_m"],
        "rpe_trans_rmse_m": r["rpe_trans_rmse_m"],
        "rpe_rot_rmse_deg": r["rpe_rot_rmse_deg"],
        "pairs": a["pairs"],
    }


def evaluate_trajectories(est_path: str | Path, gt_path: str | Path, max_dt: float = 0.02) -> dict:
    """ATE RMSE (SE(3)-aligned) and RPE (delta 1 frame) of two TUM-format trajectory files.

    Returns the JSON-ready dict {ate_rmse_m, rpe_trans_rmse_m, rpe_rot_rmse_deg, pairs}. Raises
    ValueError naming the files when the trajectories do not overlap in time.
    """
    ts_e, P_e = read_tum_trajectory(est_path)
    ts_g, P_g = read_tum_trajectory(gt_path)
    try:
        return evaluate_poses(ts_e, P_e, ts_g, P_g, max_dt)
    except ValueError as exc:
        raise ValueError(f"evaluate_trajectories({est_path}, {gt_path}): {exc}") from None
