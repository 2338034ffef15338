"""Randomised ferns: compact binary codes of whole RGB-D frames for fast keyframe retrieval.

ElasticFusion's place recognition (Whelan et al. 2015, after Glocker et al., "Real-time RGB-D
camera relocalization via randomized ferns for keyframe encoding", TVCG 2015). The frame is
shrunk to a thumbnail; each of ``num_ferns`` ferns reads one random thumbnail pixel and compares
each of its channels (R, G, B, depth, and optionally a semantic label channel as ObjectFusion's
§3.5 adds) with a random threshold, giving a small integer code per fern. Two frames are compared
by the fraction of ferns whose codes differ (the block-Hamming dissimilarity, in [0, 1]).

Everything is vectorised: encoding is one gather and one comparison over ``num_ferns x channels``
values; a query is compared with every stored code by one (K, num_ferns) equality.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class FernConfig:
    """The fern encoder and its database."""

    # Number of ferns (EF: 500). Each costs one byte per stored keyframe.
    num_ferns: int = 500
    # Thumbnail size the ferns read (pixels; EF encodes an 80x60 thumbnail of 640x480 frames).
    thumbnail_width: int = 80
    thumbnail_height: int = 60
    # Range of the random depth thresholds, metres (EF: 0.8-4 m, the Kinect's useful range; a
    # pixel without depth reads as 0, i.e. below every threshold).
    depth_min_m: float = 0.5
    depth_max_m: float = 4.0
    # Gaussian blur of the colour thumbnail, sigma in thumbnail pixels (Glocker et al. blur their
    # 40x30 thumbnail with sigma 2.5): codes then change smoothly with the view instead of
    # flipping with every texture edge that moves by a pixel. 0 = no blur.
    blur_sigma: float = 2.5
    # Seed of the random fern positions and thresholds: the same seed gives the same encoder.
    seed: int = 0


class FernEncoder:
    """Encodes an RGB-D frame (and optionally a label image) as ``num_ferns`` small codes.

    Codes are uint8: bit c of fern f is ``channel_c(pixel_f) > threshold_{f,c}`` for the channels
    R, G, B, depth (and a 5th "label == class_f" bit when labels are given to :meth:`encode`).
    """

    def __init__(self, config: FernConfig | None = None, num_classes: int = 0) -> None:
        self.config = cfg = config or FernConfig()
        if cfg.num_ferns < 1 or cfg.thumbnail_width < 1 or cfg.thumbnail_height < 1:
            raise ValueError(f"FernConfig: num_ferns and the thumbnail size must be >= 1, got {cfg}")
        rng = np.random.default_rng(cfg.seed)
        n = cfg.num_ferns
        self._pixel = rng.integers(0, cfg.thumbnail_width * cfg.thumbnail_height, size=n)
        # Colour thresholds uniform over the byte range, depth thresholds over the useful range.
        self._thr_rgb = rng.uniform(0.0, 255.0, size=(n, 3)).astype(np.float32)
        self._thr_depth = rng.uniform(cfg.depth_min_m, cfg.depth_max_m, size=n).astype(np.float32)
        self.num_classes = int(num_classes)
        # The label bit of a fern asks "is this pixel of class c?" for a random class c.
        self._label_class = rng.integers(1, max(self.num_classes, 1) + 1, size=n)

    def thumbnail(self, color: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(h, w, 3) float32 colour (area-averaged) and (h, w) float32 depth (nearest: averaging
        across holes and edges would invent depths) thumbnails."""
        size = (self.config.thumbnail_width, self.config.thumbnail_height)
        c = cv2.resize(np.ascontiguousarray(color), size, interpolation=cv2.INTER_AREA).astype(np.float32)
        if self.config.blur_sigma > 0:
            c = cv2.GaussianBlur(c, (0, 0), self.config.blur_sigma)
        # Nearest sampling picks pixels unchanged, so non-finite depths are cleaned on the thumbnail
        # (not on the whole frame).
        d = np.nan_to_num(cv2.resize(np.ascontiguousarray(depth, np.float32), size, interpolation=cv2.INTER_NEAREST))
        return c, d

    def encode(self, color: np.ndarray, depth: np.ndarray, labels: np.ndarray | None = None) -> np.ndarray:
        """(num_ferns,) uint8 codes of one frame.

        color: HxWx3 uint8 RGB; depth: HxW float32 metres (0 = none); labels: optional HxW integer
        class image (0 = none, classes 1..num_classes), the semantic channel.
        """
        if color.ndim != 3 or color.shape[2] != 3 or depth.shape != color.shape[:2]:
            raise ValueError(f"FernEncoder.encode: need HxWx3 colour and HxW depth, got {color.shape} and {depth.shape}")
        c, d = self.thumbnail(color, depth)
        rgb = c.reshape(-1, 3)[self._pixel]
        z = d.reshape(-1)[self._pixel]
        bits = (rgb > self._thr_rgb).astype(np.uint8)
        code = bits[:, 0] | (bits[:, 1] << 1) | (bits[:, 2] << 2) | ((z > self._thr_depth).astype(np.uint8) << 3)
        if labels is not None:
            if labels.shape != depth.shape:
                raise ValueError(f"FernEncoder.encode: labels must be {depth.shape}, got {labels.shape}")
            size = (self.config.thumbnail_width, self.config.thumbnail_height)
            lab = cv2.resize(np.asarray(labels, np.int32).astype(np.float32), size, interpolation=cv2.INTER_NEAREST)
            code |= (lab.reshape(-1)[self._pixel].astype(np.int64) == self._label_class).astype(np.uint8) << 4
        return code.astype(np.uint8)


class FernDatabase:
    """Stored fern codes of keyframes, queried by block-Hamming dissimilarity."""

    def __init__(self, num_ferns: int) -> None:
        self._codes = np.zeros((0, num_ferns), dtype=np.uint8)
        self.ids: list[int] = []

    def __len__(self) -> int:
        return len(self.ids)

    def add(self, code: np.ndarray, key: int) -> None:
        """Store ``code`` under ``key`` (e.g. a keyframe's index)."""
        self._codes = np.concatenate([self._codes, code[None].astype(np.uint8)])
        self.ids.append(int(key))

    def dissimilarity(self, code: np.ndarray) -> np.ndarray:
        """(K,) float64: fraction of ferns whose code differs from ``code``, per stored keyframe."""
        if not self.ids:
            return np.zeros(0)
        return (self._codes != code[None]).mean(axis=1)

    def nearest(self, code: np.ndarray, k: int = 1) -> list[tuple[int, float]]:
        """Up to ``k`` (key, dissimilarity) pairs, most similar first."""
        d = self.dissimilarity(code)
        order = np.argsort(d, kind="stable")[:k]
        return [(self.ids[i], float(d[i])) for i in order]

    def state_dict(self) -> dict:
        """The stored codes ((K, num_ferns) uint8) and their keys ((K,) int64)."""
        return {"codes": self._codes.copy(), "ids": np.asarray(self.ids, dtype=np.int64)}

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`; raises ValueError when the shapes do not fit this database."""
        codes = np.asarray(state["codes"])
        ids = np.asarray(state["ids"]).reshape(-1)
        if codes.ndim != 2 or codes.shape[1] != self._codes.shape[1] or len(codes) != len(ids):
            raise ValueError(f"fern database state: codes {codes.shape} and ids {ids.shape} do not fit "
                             f"{self._codes.shape[1]} ferns")
        self._codes = codes.astype(np.uint8)
        self.ids = [int(i) for i in ids]
