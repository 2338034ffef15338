"""Relocalisation of a lost camera against the keyframe database, verified against the map.

When tracking is lost, each frame proposes candidate poses and accepts one only after geometric
verification:

1. retrieval: the ``top_k`` keyframes whose fern codes are nearest the frame's
   (:mod:`surfels.ferns`);
2. per retrieved keyframe, a wide-baseline pose from keypoint matches (ORB by default; Lowe's
   ratio test) against the keyframe's 3D points by PnP-RANSAC (``cv2.solvePnPRansac``), and
   the keyframe's own pose (ElasticFusion's candidate: right when the camera is back near it);
3. the last trusted pose (right when the view was only blocked for a while, e.g. by a person);
4. verification (done by the caller, :class:`surfels.slam.SurfelSLAM`): ICP + RGB against the
   map rendered at the candidate, passing the same trust tests as a tracked frame
   (:mod:`surfels.tracking_quality`) plus a stricter explained-depth fraction; the best passing
   candidate (most inliers) wins.

No candidate is accepted without verification, so a wrong retrieval costs time, not the map.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from surfels.camera import Intrinsics
from surfels.keyframes import Keyframe, KeypointExtractor


@dataclass
class RelocalisationConfig:
    """Candidates and verification of relocalisation (active only while lost)."""

    # Relocalise when lost (needs the keyframe database for all but the last-pose candidate).
    enabled: bool = True
    # Keyframes retrieved per frame by fern similarity (each gives up to two candidates).
    top_k: int = 3
    # Retrieved keyframes whose fern dissimilarity exceeds this are not tried (1 = try all):
    # unrelated views differ in about 70-80 % of ferns (random views of one room: ~0.75).
    max_dissimilarity: float = 0.9
    # Lowe's ratio test on keypoint matches (best / second-best descriptor distance).
    ratio: float = 0.8
    # PnP-RANSAC inlier reprojection threshold, pixels of the frame's own resolution.
    pnp_reprojection_px: float = 4.0
    # RANSAC iterations of PnP.
    pnp_iterations: int = 200
    # A PnP pose needs at least this many RANSAC inliers (fewer are often chance alignments).
    pnp_min_inliers: int = 20
    # Verification: minimum fraction of the frame's depth that the map explains at the refined
    # candidate, as a multiple of what trusted frames explained before the loss (the reference of
    # tracking_quality). Stricter than tracking's 0.5: a wrong relocalisation re-anchors every
    # later frame, so only a clear agreement is accepted.
    min_relative_explained: float = 0.8


@dataclass
class Candidate:
    """A pose to verify. source: "pnp", "keyframe" or "last pose"; keyframe: its frame (-1 = none);
    T_wc: 4x4 camera-to-world; pnp_inliers: RANSAC inliers (0 unless from PnP)."""

    source: str
    keyframe: int
    T_wc: np.ndarray
    pnp_inliers: int = 0
    fern_dissimilarity: float = float("nan")


def match_keypoints(desc_a: np.ndarray, desc_b: np.ndarray, norm: int, ratio: float) -> np.ndarray:
    """(M, 2) index pairs (into a, into b) of matches that pass Lowe's ratio test."""
    if len(desc_a) < 2 or len(desc_b) < 2:
        return np.zeros((0, 2), np.int64)
    knn = cv2.BFMatcher(norm).knnMatch(desc_a, desc_b, k=2)
    pairs = [(m[0].queryIdx, m[0].trainIdx) for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    return np.asarray(pairs, np.int64).reshape(-1, 2)


def pnp_pose(kf: Keyframe, uv: np.ndarray, desc: np.ndarray, norm: int, K: Intrinsics,
             config: RelocalisationConfig) -> tuple[np.ndarray | None, int]:
    """T_wc of a frame with keypoints ``uv`` (N, 2) / descriptors from matches to keyframe ``kf``
    by PnP-RANSAC, and its inlier count; (None, inliers) when no pose has enough inliers."""
    pairs = match_keypoints(desc, kf.descriptors, norm, config.ratio)
    if len(pairs) < max(config.pnp_min_inliers, 6):
        return None, 0
    pts_w = kf.points_c[pairs[:, 1]] @ kf.T_wc[:3, :3].T + kf.T_wc[:3, 3]
    img = uv[pairs[:, 0]].astype(np.float64)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        pts_w.astype(np.float64), img, K.K.astype(np.float64), None,
        iterationsCount=config.pnp_iterations, reprojectionError=config.pnp_reprojection_px,
        confidence=0.999, flags=cv2.SOLVEPNP_EPNP,
    )
    n_in = 0 if inl is None else len(inl)
    if not ok or n_in < config.pnp_min_inliers:
        return None, n_in
    # Refine on the inliers (Levenberg-Marquardt from the RANSAC pose).
    idx = inl[:, 0]
    rvec, tvec = cv2.solvePnPRefineLM(pts_w[idx].astype(np.float64), img[idx], K.K.astype(np.float64), None, rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    T_cw = np.eye(4)
    T_cw[:3, :3], T_cw[:3, 3] = R, tvec[:, 0]
    T_wc = np.eye(4)
    T_wc[:3, :3], T_wc[:3, 3] = R.T, -R.T @ tvec[:, 0]
    return T_wc, n_in


def relocalisation_candidates(retrieved: list[tuple[Keyframe, float]], uv: np.ndarray, desc: np.ndarray,
                              extractor: KeypointExtractor, K: Intrinsics, config: RelocalisationConfig,
                              last_pose: np.ndarray | None) -> list[Candidate]:
    """Candidates in the order they are worth verifying: PnP poses (most inliers first), the
    retrieved keyframes' own poses, then the last trusted pose."""
    pnp, kf_poses = [], []
    for kf, dis in retrieved:
        if dis > config.max_dissimilarity:
            continue
        T, n_in = pnp_pose(kf, uv, desc, extractor.norm, K, config)
        if T is not None:
            pnp.append(Candidate("pnp", kf.frame, T, n_in, dis))
        kf_poses.append(Candidate("keyframe", kf.frame, kf.T_wc.copy(), 0, dis))
    pnp.sort(key=lambda c: -c.pnp_inliers)
    out = pnp + kf_poses
    if last_pose is not None:
        out.append(Candidate("last pose", -1, np.asarray(last_pose, np.float64).copy()))
    return out
