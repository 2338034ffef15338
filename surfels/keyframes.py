"""Keyframe database for relocalisation: fern codes for retrieval, keypoints for wide-baseline poses.

A keyframe is a tracked frame that looks unlike every stored one (its fern code's dissimilarity
to all of them exceeds ``add_dissimilarity``). It stores its pose, its fern code and its binary
keypoints with their 3D points (camera frame, from the frame's own depth), so that a later frame
can be registered to it by PnP-RANSAC on keypoint matches.

The keypoint extractor is an interface (:class:`KeypointExtractor`): OpenCV's ORB by default; a
learned binary descriptor such as GCNv2 (Tang et al. 2019) fits the same two-method interface.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np

from surfels.camera import Intrinsics
from surfels.ferns import FernConfig, FernDatabase, FernEncoder


class KeypointExtractor(Protocol):
    """Detects keypoints with binary descriptors in a grey image.

    ``norm``: the OpenCV norm that compares two descriptors (cv2.NORM_HAMMING for binary ones).
    """

    norm: int

    def extract(self, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) float32 pixel coordinates (u, v) and (N, D) uint8 descriptors of a HxW uint8 image."""
        ...


class OrbExtractor:
    """OpenCV ORB (Rublee et al. 2011): FAST corners, rotated BRIEF 256-bit descriptors."""

    norm = cv2.NORM_HAMMING

    def __init__(self, n_features: int = 500) -> None:
        self._orb = cv2.ORB_create(nfeatures=int(n_features))

    def extract(self, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        kps, desc = self._orb.detectAndCompute(gray, None)
        if desc is None or not kps:
            return np.zeros((0, 2), np.float32), np.zeros((0, 32), np.uint8)
        return np.array([k.pt for k in kps], dtype=np.float32), desc


@dataclass
class KeyframeConfig:
    """When frames become keyframes, and what they store."""

    # Keep a keyframe database (needed by relocalisation).
    enabled: bool = True
    # A tracked frame becomes a keyframe when its fern dissimilarity to every stored keyframe
    # exceeds this (fraction of ferns that differ). With the blurred 80x60 thumbnail, a view
    # 2 cm / 1.5 degrees away differs in 5-10 % of the ferns and unrelated views of one room in
    # 25-40 %: 0.2 stores a keyframe every few tens of centimetres or ~10 degrees of motion.
    add_dissimilarity: float = 0.2
    # Keypoints detected per keyframe (and per relocalising frame).
    n_features: int = 500
    ferns: FernConfig = field(default_factory=FernConfig)


@dataclass
class Keyframe:
    """One stored view. frame: the SLAM's step counter; T_wc: 4x4 camera-to-world (metres);
    code: fern code; uv: (N, 2) keypoints with valid depth; points_c: (N, 3) their camera-frame
    points (metres); descriptors: (N, D) uint8."""

    frame: int
    T_wc: np.ndarray
    code: np.ndarray
    uv: np.ndarray
    points_c: np.ndarray
    descriptors: np.ndarray


def gray_image(color: np.ndarray) -> np.ndarray:
    """HxW uint8 grey of an HxWx3 uint8 RGB image."""
    return cv2.cvtColor(np.ascontiguousarray(color), cv2.COLOR_RGB2GRAY)


def keypoint_points(uv: np.ndarray, depth: np.ndarray, K: Intrinsics, max_rel_step: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """(M,) indices of the keypoints with a reliable depth and (M, 3) their camera-frame points
    (metres), reading the depth at the nearest pixel.

    Corners often sit on depth edges, where the pixel's depth may belong to either side: a
    keypoint whose 3x3 neighbourhood spans more than ``max_rel_step`` of its depth (or has a
    hole) is dropped.
    """
    if len(uv) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3))
    d = np.nan_to_num(np.asarray(depth, np.float32))
    lo = cv2.erode(np.where(d > 0, d, np.inf).astype(np.float32), np.ones((3, 3), np.uint8))
    hi = cv2.dilate(d, np.ones((3, 3), np.uint8))
    ui = np.clip(np.round(uv[:, 0]).astype(np.int64), 0, depth.shape[1] - 1)
    vi = np.clip(np.round(uv[:, 1]).astype(np.int64), 0, depth.shape[0] - 1)
    z = d[vi, ui].astype(np.float64)
    flat = (hi[vi, ui] - lo[vi, ui]) <= max_rel_step * z
    keep = np.flatnonzero((z > 0) & flat)
    z = z[keep]
    pts = np.stack([(uv[keep, 0] - K.cx) / K.fx * z, (uv[keep, 1] - K.cy) / K.fy * z, z], axis=1)
    return keep, pts


class KeyframeDatabase:
    """Keyframes with fern codes (retrieval) and keypoints (PnP). ``intrinsics``: the frames' camera."""

    def __init__(self, intrinsics: Intrinsics, config: KeyframeConfig | None = None,
                 extractor: KeypointExtractor | None = None) -> None:
        self.intrinsics = intrinsics
        self.config = config or KeyframeConfig()
        self.encoder = FernEncoder(self.config.ferns)
        self.ferns = FernDatabase(self.config.ferns.num_ferns)
        self.extractor = extractor or OrbExtractor(self.config.n_features)
        self.keyframes: list[Keyframe] = []

    def __len__(self) -> int:
        return len(self.keyframes)

    def encode(self, color: np.ndarray, depth: np.ndarray) -> np.ndarray:
        return self.encoder.encode(color, depth)

    def wants(self, code: np.ndarray) -> bool:
        """Whether a frame with fern ``code`` is new enough to become a keyframe."""
        d = self.ferns.dissimilarity(code)
        return d.size == 0 or float(d.min()) > self.config.add_dissimilarity

    def add(self, frame: int, T_wc: np.ndarray, color: np.ndarray, depth: np.ndarray, code: np.ndarray | None = None) -> Keyframe:
        """Store a tracked frame (colour HxWx3 uint8, depth HxW metres at the database's intrinsics)."""
        code = self.encode(color, depth) if code is None else code
        uv, desc = self.extractor.extract(gray_image(color))
        keep, pts = keypoint_points(uv, depth, self.intrinsics)
        kf = Keyframe(int(frame), np.asarray(T_wc, np.float64).copy(), code, uv[keep], pts, desc[keep])
        self.ferns.add(code, len(self.keyframes))
        self.keyframes.append(kf)
        return kf

    def nearest(self, code: np.ndarray, k: int) -> list[tuple[Keyframe, float]]:
        """Up to ``k`` (keyframe, fern dissimilarity), most similar first."""
        return [(self.keyframes[i], d) for i, d in self.ferns.nearest(code, k)]

    # ------------------------------------------------------------------------------ checkpoints

    def state_dict(self) -> dict:
        """The keyframes as flat arrays (their keypoints concatenated, ``offsets`` (K+1,) marking
        each keyframe's rows) and the fern database. The encoder and extractor are rebuilt from
        the config (the ferns' random layout comes from its seed)."""
        kfs = self.keyframes
        counts = [len(k.uv) for k in kfs]
        desc_width = kfs[0].descriptors.shape[1] if kfs else 32
        return {
            "frames": np.asarray([k.frame for k in kfs], dtype=np.int64),
            "poses": np.stack([k.T_wc for k in kfs]).astype(np.float64) if kfs else np.zeros((0, 4, 4)),
            "codes": np.stack([k.code for k in kfs]).astype(np.uint8) if kfs else np.zeros((0, self.config.ferns.num_ferns), np.uint8),
            "offsets": np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
            "uv": np.concatenate([k.uv for k in kfs]).astype(np.float32) if kfs else np.zeros((0, 2), np.float32),
            "points_c": np.concatenate([k.points_c for k in kfs]).astype(np.float64) if kfs else np.zeros((0, 3)),
            "descriptors": np.concatenate([k.descriptors for k in kfs]).astype(np.uint8) if kfs else np.zeros((0, desc_width), np.uint8),
            "ferns": self.ferns.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`; raises ValueError naming the field that does not fit."""
        frames = np.asarray(state["frames"], dtype=np.int64).reshape(-1)
        poses = np.asarray(state["poses"], dtype=np.float64)
        codes = np.asarray(state["codes"])
        off = np.asarray(state["offsets"], dtype=np.int64).reshape(-1)
        uv, pts, desc = (np.asarray(state[k]) for k in ("uv", "points_c", "descriptors"))
        k = len(frames)
        if poses.shape != (k, 4, 4) or codes.shape != (k, self.config.ferns.num_ferns) or off.shape != (k + 1,):
            raise ValueError(f"keyframe state: poses {poses.shape}, codes {codes.shape}, offsets {off.shape} "
                             f"do not fit {k} keyframes of {self.config.ferns.num_ferns} ferns")
        if off[0] != 0 or np.any(np.diff(off) < 0) or not (len(uv) == len(pts) == len(desc) == off[-1]):
            raise ValueError(f"keyframe state: offsets do not match {len(uv)} keypoints")
        self.ferns.load_state_dict(state["ferns"])
        self.keyframes = [
            Keyframe(int(frames[i]), poses[i].copy(), codes[i].astype(np.uint8), uv[off[i]:off[i + 1]].astype(np.float32),
                     pts[off[i]:off[i + 1]].astype(np.float64), desc[off[i]:off[i + 1]].astype(np.uint8))
            for i in range(k)
        ]
