"""Free-space violation removal of *stable* surfels (ElasticFusion's free-space test, issue 12).

``surfels.fusion.free_space_mask`` removes unstable surfels that the live depth sees through. A
surfel that was stable before its object moved (a chair pulled 40 cm, a person who sat still and
left) is kept by that test, so the map would show the object at its old and new place. Here a
stable surfel is removed once the live depth has seen through it in ``frames`` frames without it
being re-observed in between: the sensor measured a surface behind it, so the space it occupies is
free. Each frame every stable surfel
that projects into the image (not only the one a pixel's render shows: the far side of a moved
box, seen earlier from behind, lies behind its near side and is never the nearest surfel of its
pixel, yet the live depth sees through it as well) counts one violation when the pixel's live
depth - the minimum over its 3x3 neighbourhood, so that a 1-pixel misregistration at a silhouette
never counts - lies behind it by more than ``free_space_margin + free_space_rel * z``; a surfel the
frame associated (its ``t`` is the current frame) starts again from zero. A surfel behind the live
surface (occluded) gets no evidence either way. Pixels of the dynamic mask are no evidence (a
person in front of a surfel says nothing about it).
The count lives in the map channel ``free_space_violations``.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from surfels.camera import Intrinsics
from surfels.config import FusionConfig, MapConfig
from surfels.map import SurfelMap
from surfels.preprocess import Measurement

CHANNEL = "free_space_violations"


def stable_free_space_mask(surfel_map: SurfelMap, intrinsics: Intrinsics, meas: Measurement, T_wc: np.ndarray, frame: int,
                           fusion: FusionConfig, map_config: MapConfig, frames: int,
                           dynamic: np.ndarray | None = None) -> torch.Tensor:
    """(N,) bool: stable surfels seen through in ``frames`` frames (see the module docstring).

    intrinsics: the camera of ``meas`` (the frame's measurements, e.g. at the fusion resolution),
    at pose ``T_wc``; dynamic: HxW bool pixels to ignore (None = none). Updates the violation
    counts as a side effect.
    """
    counts = surfel_map.add_channel(CHANNEL, None, torch.int16, 0)
    n = len(surfel_map)
    out = torch.zeros(n, dtype=torch.bool, device=surfel_map.device)
    if n == 0 or frames <= 0:
        return out
    # Re-observed surfels start again.
    counts.masked_fill_(surfel_map.t >= int(frame), 0)
    z = meas.vertex[..., 2].cpu().numpy()
    z = np.where(meas.has_depth.cpu().numpy(), z, 0.0).astype(np.float32)
    if dynamic is not None:
        z = np.where(dynamic, 0.0, z).astype(np.float32)
    h, w = z.shape
    # 3x3 minimum with missing depth as 0: a pixel next to a nearer surface or a hole is no evidence.
    z_min = torch.from_numpy(cv2.erode(z, np.ones((3, 3), np.uint8))).to(surfel_map.device).reshape(-1)
    rows = torch.nonzero((surfel_map.confidence >= map_config.confidence_threshold) & (surfel_map.t < int(frame))).squeeze(1)
    if rows.numel() == 0:
        return out
    T = torch.as_tensor(np.asarray(T_wc, dtype=np.float64), dtype=torch.float32, device=surfel_map.device)
    p = (surfel_map.position.index_select(0, rows) - T[:3, 3]) @ T[:3, :3]
    z_s = p[:, 2]
    front = z_s > 1e-3
    zs_safe = torch.where(front, z_s, torch.ones_like(z_s))
    u = torch.round(intrinsics.fx * p[:, 0] / zs_safe + intrinsics.cx)
    v = torch.round(intrinsics.fy * p[:, 1] / zs_safe + intrinsics.cy)
    inside = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    rows, z_s = rows[inside], z_s[inside]
    zm = z_min.index_select(0, (v[inside] * w + u[inside]).long())
    behind = (zm > 0) & (zm > z_s + (fusion.free_space_margin + fusion.free_space_rel * zm))
    hit = rows[behind]
    if hit.numel():
        counts.index_add_(0, hit, torch.ones_like(hit, dtype=torch.int16))
        out[hit] = counts.index_select(0, hit) >= frames
    return out
