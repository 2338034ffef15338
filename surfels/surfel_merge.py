"""Merge the two copies of a surface that a loop closure has brought together.

Before a closure the map holds a place twice: the inactive copy mapped long ago and the active
copy mapped again on the way back, apart by the drift between. The closure's deformation moves the
active copy onto the inactive one, but both stay: every later render and fusion sees two surfels
per spot, and a surface a few millimetres thick. ElasticFusion removes such pairs as its fusion
and cleaning meet them; here one vectorised pass does it right after the closure, over the
surfels the closing camera sees (the deformed region):

- each surfel of one copy (``source``, the active copy) looks up its nearest surfel of the other
  copy (``target``, the inactive one) with a k-d tree (``scipy.spatial.cKDTree``) built over the
  region's target surfels only;
- the pair coincides when the two lie within fusion's association tolerance of each other along
  the target's normal (the closure's remaining misalignment, not a separate surface), within the
  larger disc radius across it (the discs overlap), and their normals within
  ``max_normal_angle_deg`` (the same surface side);
- each target surfel absorbs every source surfel that chose it: position, normal (renormalised),
  colour and radius become the confidence-weighted average of the group (ElasticFusion's fusion
  update), confidence their sum, creation time the earliest and last-update time the latest; the
  absorbed source rows are removed. Extra channels (label probabilities, instance ids) are the
  target's: it is the surfel that stays.

Surfels of one copy are never merged with each other: neighbours on one surface overlap by design.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from surfels.map import SurfelMap


@dataclass
class SurfelMergeConfig:
    """When two surfels of different copies of a surface count as one."""

    # Merge after each accepted loop closure (and after a view found aligned is reactivated,
    # whose two copies coincide already). Off = both copies stay (before issue 11, session 8).
    enabled: bool = True
    # Largest distance along the kept surfel's normal: max_normal_distance_m plus
    # max_normal_distance_rel times the surfel's distance from the closing camera (metres), the
    # tolerance fusion's association gives a measurement at that depth (FusionConfig
    # assoc_depth_abs / assoc_depth_rel: 1 cm + 2 %), so two surfels that fusion would take for one
    # surface are one. The copies a closure brings together lie within its residual (7-9 mm on
    # the synthetic drift loop), the surface's own noise being larger far away.
    max_normal_distance_m: float = 0.01
    max_normal_distance_rel: float = 0.02
    # Largest angle between the two normals (degrees; fusion's association uses 30).
    max_normal_angle_deg: float = 30.0


def merge_copies(smap: SurfelMap, source: torch.Tensor, target: torch.Tensor, config: SurfelMergeConfig,
                 eye: np.ndarray | None = None) -> tuple[torch.Tensor, int]:
    """Merge ``source`` surfels (N,) bool into coinciding ``target`` surfels (N,) bool of ``smap``
    in place (see the module docstring). ``eye``: the closing camera's centre (3,) world metres,
    from which max_normal_distance_rel measures depth (None: the absolute tolerance alone). Returns (the old -> new row map of the removal, (N,)
    int64 with -1 for removed rows, as :meth:`SurfelMap.keep`; None when nothing merged) and the
    number of source surfels merged away."""
    src = torch.nonzero(source & ~target).squeeze(1)
    dst = torch.nonzero(target).squeeze(1)
    if src.numel() == 0 or dst.numel() == 0:
        return None, 0
    pos = smap.position
    p_dst = pos[dst].double().cpu().numpy()
    p_src = pos[src].double().cpu().numpy()
    r_all = smap.radius
    # No pair can be farther apart than the larger radius across plus the normal tolerance.
    if eye is None or config.max_normal_distance_rel <= 0:
        tol_dst = torch.full((len(smap),), config.max_normal_distance_m, device=smap.device)
    else:
        e = torch.as_tensor(np.asarray(eye, dtype=np.float64).reshape(3), dtype=torch.float32, device=smap.device)
        tol_dst = (pos - e).norm(dim=1).mul_(config.max_normal_distance_rel).add_(config.max_normal_distance_m)
    reach = math.hypot(max(float(r_all[src].max()), float(r_all[dst].max())), float(tol_dst[dst].max()))
    d, j = cKDTree(p_dst).query(p_src, k=1, distance_upper_bound=reach)
    found = np.isfinite(d)
    if not found.any():
        return None, 0
    s = src[torch.from_numpy(np.nonzero(found)[0]).to(src.device)]
    t = dst[torch.from_numpy(j[found]).to(dst.device)]
    n_s, n_t = smap.normal[s], smap.normal[t]
    diff = pos[s] - pos[t]
    along = (diff * n_t).sum(1)
    across = (diff - along[:, None] * n_t).norm(dim=1)
    ok = ((along.abs() <= tol_dst[t])
          & (across <= torch.maximum(r_all[s], r_all[t]))
          & ((n_s * n_t).sum(1) >= math.cos(math.radians(config.max_normal_angle_deg))))
    s, t = s[ok], t[ok]
    if s.numel() == 0:
        return None, 0
    # Confidence-weighted sums over each target's group (the target itself included).
    c = smap.confidence
    cs = c[s].clamp(min=1e-6)
    groups, inv = torch.unique(t, return_inverse=True)
    cw = c[groups].clamp(min=1e-6).clone().index_add_(0, inv, cs)

    def average(field: torch.Tensor) -> torch.Tensor:
        w0 = c[groups].clamp(min=1e-6)
        acc = field[groups] * (w0 if field.ndim == 1 else w0[:, None])
        add = field[s] * (cs if field.ndim == 1 else cs[:, None])
        return acc.index_add_(0, inv, add) / (cw if field.ndim == 1 else cw[:, None])

    new_pos, new_nrm, new_col, new_rad = average(pos), average(smap.normal), average(smap.color), average(r_all)
    new_nrm = new_nrm / new_nrm.norm(dim=1, keepdim=True).clamp(min=1e-12)
    t0_min = smap.t0[groups].clone().scatter_reduce_(0, inv, smap.t0[s], reduce="amin")
    t_max = smap.t[groups].clone().scatter_reduce_(0, inv, smap.t[s], reduce="amax")
    smap.position[groups] = new_pos
    smap.normal[groups] = new_nrm
    smap.color[groups] = new_col
    smap.radius[groups] = new_rad
    smap.confidence[groups] = c[groups] + torch.zeros_like(cw).index_add_(0, inv, c[s])
    smap.t0[groups] = t0_min
    smap.t[groups] = t_max
    drop = torch.zeros(len(smap), dtype=torch.bool, device=smap.device)
    drop[s] = True
    return smap.remove(drop), int(s.numel())


def in_view(smap: SurfelMap, T_wc: np.ndarray, width: int, height: int, fx: float, fy: float, cx: float, cy: float,
            max_depth_m: float) -> torch.Tensor:
    """(N,) bool: surfels whose centre projects into the ``width`` x ``height`` image of the
    pinhole camera (pixels; fy of either sign) at ``T_wc`` (camera-to-world), in front of it and
    at most ``max_depth_m`` metres deep: the region a closure at that pose deformed and merges."""
    T_cw = torch.as_tensor(np.linalg.inv(np.asarray(T_wc, dtype=np.float64)), dtype=torch.float32, device=smap.device)
    pc = smap.position @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = pc[:, 2]
    zs = z.clamp(min=1e-6)
    u = fx * pc[:, 0] / zs + cx
    v = fy * pc[:, 1] / zs + cy
    return (z > 1e-6) & (z <= max_depth_m) & (u >= -0.5) & (u < width - 0.5) & (v >= -0.5) & (v < height - 0.5)
