"""Render a surfel map into a camera: a z-buffered index map plus depth, colour, vertex, normal maps.

Method (vectorised, no loop over surfels or pixels):

1. Transform the selected surfels to the camera frame and project their centres.
2. Each surfel proposes candidate pixels: its centre pixel, and, when splatting, the pixels of a
   small square kernel (up to ``(2 * splat_max + 1)**2``) around it. A candidate pixel is kept when
   its viewing ray hits the surfel's disc (ray-plane intersection within the radius) -- the same
   test ElasticFusion's fragment shader does, so discs are drawn with their true footprint and
   orientation. The centre pixel is always kept (falling back to the centre depth at grazing
   angles) so that every visible surfel owns at least one pixel.
3. Z-buffer: one ``scatter_reduce(amin)`` over int64 keys that pack
   ``(priority bit, depth in 10 um, candidate id)``: the nearest candidate wins each pixel, ties
   broken by id, and with ``stable_confidence`` set, unstable surfels only fill pixels that no
   stable surfel covers (priority bit).
4. The winners' exact ray-disc depths give the depth map; vertices are those points in the world
   frame; normal and colour are the winning surfel's.

Why splat: a one-pixel-per-surfel render has holes wherever the surfel sampling is sparser than
the pixel grid (new viewpoint, closer camera) and lets background surfels show through foreground
gaps. Views and reprojected masks want a hole-free render (``splat_max=1`` covers surfels whose
projected radius is up to about 1.5 px, which is what fusion creates: radius ~ sqrt(2) z / f);
tracking, at the map's own resolution, does as well against the points (RenderConfig). Fusion's data
association instead renders points (``splat_max=0``) and searches a small window, as EF does with
its super-sampled index map, so that each surfel is associated with the pixels nearest to it.

fx or fy may be negative: projection uses the signed focal lengths, and only the footprint size
(a length) uses their magnitudes.
"""

from __future__ import annotations

import numpy as np
import torch

from surfels.camera import Intrinsics
from surfels.kernels import rigid_planes, window_argmin
from surfels.map import SurfelMap
from surfels.records import MapRender

_DEPTH_UNITS_PER_M = 1.0e5  # z-buffer depth quantum: 10 micrometres
_DEPTH_Q_MAX = (1 << 30) - 1  # 30 bits of depth: up to ~10.7 km
_LOW32 = (1 << 32) - 1
_EMPTY = torch.iinfo(torch.int64).max
_UNSTABLE_PENALTY = 1.0e4  # metres added to unstable surfels' depth in splat comparisons


def _pose_tensors(T_wc: np.ndarray, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """(R_cw, t_cw) as float32 tensors from a 4x4 camera-to-world pose."""
    T = np.asarray(T_wc, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"render: T_wc must be 4x4, got {T.shape}")
    R = T[:3, :3]
    t = T[:3, 3]
    R_cw = R.T
    t_cw = -R.T @ t
    return (torch.as_tensor(R_cw, dtype=torch.float32, device=device), torch.as_tensor(t_cw, dtype=torch.float32, device=device))


def empty_render(intrinsics: Intrinsics, T_wc: np.ndarray, device: torch.device | str = "cpu") -> MapRender:
    """A render with nothing in it (index -1 everywhere)."""
    h, w = intrinsics.height, intrinsics.width
    dev = torch.device(device)
    return MapRender(
        index=torch.full((h, w), -1, dtype=torch.int64, device=dev),
        depth=torch.zeros((h, w), dtype=torch.float32, device=dev),
        color=torch.zeros((h, w, 3), dtype=torch.float32, device=dev),
        vertex=torch.zeros((h, w, 3), dtype=torch.float32, device=dev),
        normal=torch.zeros((h, w, 3), dtype=torch.float32, device=dev),
        T_wc=np.asarray(T_wc, dtype=np.float64).copy(),
        intrinsics=intrinsics,
    )


def _select_rows(surfel_map: SurfelMap, mask: torch.Tensor | None) -> torch.Tensor | None:
    """Row indices of the masked surfels, or None for all."""
    if mask is None:
        return None
    if mask.shape != (len(surfel_map),) or mask.dtype != torch.bool:
        raise ValueError(f"render: mask must be ({len(surfel_map)},) bool, got {tuple(mask.shape)} {mask.dtype}")
    mask = mask.to(surfel_map.device)
    # A mask that selects everything (the whole map is in the active window, as for the first
    # active_window frames) costs no row list and no gathered copies.
    if bool(mask.all()):
        return None
    return torch.nonzero(mask).squeeze(1)


def _gather(x: torch.Tensor, rows: torch.Tensor | None) -> torch.Tensor:
    # index_select is several times faster than advanced indexing on CPU.
    return x if rows is None else x.index_select(0, rows)


def _point_zbuffer(
    surfel_map: SurfelMap,
    T_wc: np.ndarray,
    intrinsics: Intrinsics,
    rows: torch.Tensor | None,
    near: float,
    stable_confidence: float | None,
):
    """One pixel per surfel (its centre's pixel), nearest wins. Returns (pixels hit (P,), map rows of
    the winners (P,), winners' camera-frame centres (P, 3), R_cw, t_cw) or None if nothing is seen."""
    dev = surfel_map.device
    h, w = intrinsics.height, intrinsics.width
    R_cw, t_cw = _pose_tensors(T_wc, dev)
    pos = _gather(surfel_map.position, rows)
    p_c = rigid_planes(R_cw, t_cw, pos)  # 3 x N camera-frame x, y, z planes
    z = p_c[2]
    inv_z = 1.0 / z.clamp(min=1e-9)
    ui = torch.round(p_c[0] * inv_z * float(intrinsics.fx) + float(intrinsics.cx))
    vi = torch.round(p_c[1] * inv_z * float(intrinsics.fy) + float(intrinsics.cy))
    vis = (z > near) & (ui >= 0) & (ui <= w - 1) & (vi >= 0) & (vi <= h - 1)
    local = torch.nonzero(vis).squeeze(1)
    if local.numel() == 0:
        return None
    pix = (vi.index_select(0, local) * w + ui.index_select(0, local)).to(torch.int64)
    zq = (z.index_select(0, local) * _DEPTH_UNITS_PER_M).to(torch.int64).clamp_(0, _DEPTH_Q_MAX)
    key = (zq << 32) | local
    if stable_confidence is not None:
        conf = _gather(surfel_map.confidence, rows).index_select(0, local)
        key |= (conf < stable_confidence).to(torch.int64) << 62
    zbuf = torch.full((h * w,), _EMPTY, dtype=torch.int64, device=dev)
    zbuf.scatter_reduce_(0, pix, key, reduce="amin", include_self=True)
    hit = torch.nonzero(zbuf != _EMPTY).squeeze(1)
    win = zbuf.index_select(0, hit) & _LOW32
    win_rows = win if rows is None else rows.index_select(0, win)
    return hit, win_rows, p_c.index_select(1, win).T.contiguous(), R_cw, t_cw


def render_index(
    surfel_map: SurfelMap,
    T_wc: np.ndarray,
    intrinsics: Intrinsics,
    mask: torch.Tensor | None = None,
    near: float = 0.05,
) -> torch.Tensor:
    """HxW int64 index map of a one-pixel-per-surfel render (-1 = none): the cheap render that
    fusion's data association searches. Same camera conventions as :func:`render_map`."""
    h, w = intrinsics.height, intrinsics.width
    index = torch.full((h * w,), -1, dtype=torch.int64, device=surfel_map.device)
    if len(surfel_map) == 0:
        return index.view(h, w)
    res = _point_zbuffer(surfel_map, T_wc, intrinsics, _select_rows(surfel_map, mask), near, None)
    if res is not None:
        index.index_copy_(0, res[0], res[1])
    return index.view(h, w)


def _ray_disc_depth(rx, ry, centre, normal, radius, near):
    """Depth z at which the pixel ray (rx, ry, 1) meets each surfel's plane, and whether that point
    lies on the disc (within ``radius`` of the centre). All arguments broadcast; returns (z, on_disc)."""
    num = centre[..., 0] * normal[..., 0] + centre[..., 1] * normal[..., 1] + centre[..., 2] * normal[..., 2]
    den = normal[..., 0] * rx + normal[..., 1] * ry + normal[..., 2]
    den = torch.where(den.abs() > 1e-6, den, torch.full_like(den, 1e-6))
    z = num / den
    dx = rx * z - centre[..., 0]
    dy = ry * z - centre[..., 1]
    dz = z - centre[..., 2]
    on = (z > near) & (dx * dx + dy * dy + dz * dz <= radius * radius)
    return z, on


def render_map(
    surfel_map: SurfelMap,
    T_wc: np.ndarray,
    intrinsics: Intrinsics,
    mask: torch.Tensor | None = None,
    splat_max: int = 1,
    stable_confidence: float | None = None,
    near: float = 0.05,
    occlusion_margin: float = 0.01,
) -> MapRender:
    """Render ``surfel_map`` seen by a camera at pose ``T_wc`` (4x4 camera-to-world, metres).

    mask: optional (N,) bool selecting the surfels to draw (e.g. the active ones); None = all.
    splat_max: splat half-size in pixels (0 = one pixel per surfel; 1 = 3x3; 2 = 5x5).
    stable_confidence: if set, surfels with confidence below it are drawn only where no surfel at
        or above it wins the pixel.
    near: surfels nearer than this camera-frame z (metres) are not drawn.
    occlusion_margin: relative depth step (fraction of z) above which a pixel counts as seen
        through a gap of nearer surfels and is re-tested against its neighbours' discs.
    Returns a :class:`surfels.records.MapRender` (index -1 / zeros where nothing is seen).

    Splatting is done in screen space after a point z-buffer: every pixel that is empty, or whose
    depth is behind a neighbour's by more than ``occlusion_margin``, takes the nearest disc among
    the point-render winners within ``splat_max`` pixels whose disc its ray hits. The frontmost
    neighbour's disc is tried first (one test per pixel); only the pixels it does not resolve test
    all ``(2 splat_max + 1)**2 - 1`` neighbours.
    """
    if splat_max < 0:
        raise ValueError(f"render_map: splat_max must be >= 0, got {splat_max}")
    dev = surfel_map.device
    h, w = intrinsics.height, intrinsics.width
    if len(surfel_map) == 0:
        return empty_render(intrinsics, T_wc, dev)
    rows = _select_rows(surfel_map, mask)
    res = _point_zbuffer(surfel_map, T_wc, intrinsics, rows, near, stable_confidence)
    if res is None:
        return empty_render(intrinsics, T_wc, dev)
    hit, win_rows, centre_c, R_cw, t_cw = res
    fx, fy, cx, cy = float(intrinsics.fx), float(intrinsics.fy), float(intrinsics.cx), float(intrinsics.cy)
    ray_x = (torch.arange(w, device=dev, dtype=torch.float32) - cx) / fx
    ray_y = (torch.arange(h, device=dev, dtype=torch.float32) - cy) / fy

    normal_c = torch.mm(R_cw, surfel_map.normal.index_select(0, win_rows).T).T.contiguous()
    radius = surfel_map.radius.index_select(0, win_rows)
    rx = ray_x.index_select(0, hit % w)
    ry = ray_y.index_select(0, hit // w)
    # The centre pixel always shows its surfel: at its point on the surfel's plane, which for a
    # small surfel may lie a little outside the disc (up to a pixel footprint); at grazing angles,
    # where that point runs away, at the centre's depth.
    pixel_m = centre_c[:, 2] * (1.5 / min(abs(fx), abs(fy)))
    z, on = _ray_disc_depth(rx, ry, centre_c, normal_c, radius + pixel_m, near)
    z = torch.where(on, z, centre_c[:, 2])

    # Unstable surfels lose every depth comparison against stable ones (see stable_confidence).
    if stable_confidence is not None:
        penalty = (surfel_map.confidence.index_select(0, win_rows) < stable_confidence).to(torch.float32) * _UNSTABLE_PENALTY
    else:
        penalty = torch.zeros_like(z)

    idx_img = torch.full((h * w,), -1, dtype=torch.int64, device=dev)
    idx_img.index_copy_(0, hit, win_rows)
    depth_img = torch.zeros(h * w, dtype=torch.float32, device=dev)
    depth_img.index_copy_(0, hit, z)

    if splat_max > 0:
        eff = torch.full((h * w,), float("inf"), device=dev)
        eff.index_copy_(0, hit, z + penalty)
        far = eff.view(1, 1, h, w)
        # The frontmost point winner within the kernel, and where it is (a flat pixel index).
        arg, found = window_argmin(eff, h, w, splat_max)
        nearest = torch.where(found, eff.index_select(0, arg), eff)
        suspect = torch.nonzero(far.view(-1) > nearest * (1.0 + occlusion_margin)).squeeze(1)
        if suspect.numel() > 0:
            # Stage 1: a suspect pixel takes its frontmost neighbour's disc when its ray hits that
            # disc in front of what it shows (one disc test per pixel; this decides most of them).
            # Stage 2: the pixels still unresolved test every neighbour's disc and take the
            # nearest hit, so a farther surface never shows through a foreground gap that some
            # other neighbour's disc covers.
            slot = torch.full((h * w,), -1, dtype=torch.int64, device=dev)
            slot.index_copy_(0, hit, torch.arange(hit.numel(), device=dev))
            far_flat = far.view(-1)
            nslot = slot.index_select(0, arg.view(-1).index_select(0, suspect))
            zn, on_n = _ray_disc_depth(
                ray_x.index_select(0, suspect % w), ray_y.index_select(0, suspect // w),
                centre_c.index_select(0, nslot), normal_c.index_select(0, nslot), radius.index_select(0, nslot), near,
            )
            better = on_n & (zn + penalty.index_select(0, nslot) < far_flat.index_select(0, suspect))
            take = suspect[better]
            idx_img[take] = win_rows.index_select(0, nslot[better])
            depth_img[take] = zn[better]
            rest = suspect[~better]
            if rest.numel() > 0:
                su, sv = rest % w, rest // w
                rng = torch.arange(-splat_max, splat_max + 1, device=dev)
                ov, ou = torch.meshgrid(rng, rng, indexing="ij")
                keep = (ou != 0) | (ov != 0)
                ou, ov = ou[keep], ov[keep]
                nu = (su[:, None] + ou[None, :]).clamp_(0, w - 1)
                nv = (sv[:, None] + ov[None, :]).clamp_(0, h - 1)
                nslot = slot.index_select(0, (nv * w + nu).view(-1)).view(nu.shape)
                has = nslot >= 0
                safe = nslot.clamp(min=0).view(-1)
                c_n = centre_c.index_select(0, safe).view(*nu.shape, 3)
                n_n = normal_c.index_select(0, safe).view(*nu.shape, 3)
                r_n = radius.index_select(0, safe).view(nu.shape)
                zn, on_n = _ray_disc_depth(ray_x.index_select(0, su)[:, None], ray_y.index_select(0, sv)[:, None], c_n, n_n, r_n, near)
                zn = torch.where(on_n & has, zn + penalty.index_select(0, safe).view(nu.shape), torch.full_like(zn, float("inf")))
                best_z, best_k = zn.min(dim=1)
                better = best_z < far_flat.index_select(0, rest)
                take = rest[better]
                best_slot = nslot.gather(1, best_k[:, None]).squeeze(1)[better]
                idx_img[take] = win_rows.index_select(0, best_slot)
                depth_img[take] = best_z[better] - penalty.index_select(0, best_slot)

    # Dense per-pixel gathers (index_select is much faster than scattering 3-vectors on CPU),
    # written straight into the output images (no zero-filled buffers copied over).
    valid = idx_img >= 0
    safe = idx_img.clamp(min=0)
    vmask = valid.to(torch.float32)[:, None]
    z = depth_img
    pts_c = torch.stack([(ray_x[None, :] * z.view(h, w)).view(-1), (ray_y[:, None] * z.view(h, w)).view(-1), z])  # 3 x HW
    # world = R_wc p_c + t_wc with R_wc = R_cw^T, t_wc = -R_wc t_cw
    R_wc = R_cw.T
    pts_w = rigid_planes(R_wc, -(R_wc @ t_cw), pts_c.T)
    vertex = torch.empty((h, w, 3), dtype=torch.float32, device=dev)
    torch.mul(pts_w.T, vmask, out=vertex.view(-1, 3))
    normal = torch.index_select(surfel_map.normal, 0, safe).mul_(vmask).view(h, w, 3)
    color = torch.index_select(surfel_map.color, 0, safe).mul_(vmask).view(h, w, 3)
    return MapRender(index=idx_img.view(h, w), depth=z.view(h, w), color=color, vertex=vertex, normal=normal,
                     T_wc=np.asarray(T_wc, dtype=np.float64).copy(), intrinsics=intrinsics)
