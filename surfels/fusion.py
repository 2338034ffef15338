"""ElasticFusion's surfel fusion of one measured frame into the map (Whelan et al. 2016, §3.2-3.3).

Per frame, at the tracked pose T_wc:

1. Data association (projective): the active map is point-rendered into an index map
   (:func:`surfels.render.render_index`, one pixel per surfel). Every valid measurement pixel looks
   at the surfels in a (2 w + 1)^2 window around it (EF searches the same ~1-pixel window of its
   4x super-sampled index map) and keeps the candidate nearest to its viewing ray among those whose
   depth differs by less than ``assoc_depth_abs + assoc_depth_rel * z`` and whose normal is within
   ``assoc_normal_angle_deg`` of the measured one. First only the pixel's own surfel is tested
   (or, where no centre projects, the window's frontmost surfel, found by one window minimum); the
   whole window is searched only for the pixels that fail.
2. Update: each associated surfel takes the confidence-weighted average of itself and all its
   measurements, ``x <- (c x + sum a_i x_i) / (c + sum a_i)``, for position, normal (renormalised),
   colour and radius, counting only measurements whose radius is <= (1 + delta) times the surfel's
   (a much coarser measurement must not blur a fine surfel); its confidence grows by the sum of all
   its measurements' confidences and its last-update time becomes the current frame.
   Because a surfel owns exactly one pixel of the point render, per-surfel sums are accumulated
   per index-map pixel in preallocated buffers (no sort / unique per frame).
3. New surfels at every valid pixel that associated with nothing.
4. Cleaning (:func:`clean_map`): unstable surfels (confidence below the threshold) older than the
   unstable window are removed, and, optionally, unstable surfels the live depth sees through
   (nearer than the measured surface by a margin: free space).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from surfels.camera import Intrinsics
from surfels.config import FusionConfig, MapConfig
from surfels.kernels import rigid_planes, window_argmin
from surfels.map import SurfelMap
from surfels.preprocess import Measurement, unit_ray_planes
from surfels.render import render_index

_FAR = 1.0e6  # metres: the camera-frame centre of "no surfel" (fails every depth test)


def _pose_tensors(T_wc: np.ndarray, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    T = torch.as_tensor(np.asarray(T_wc, dtype=np.float64), dtype=torch.float32, device=device)
    return T[:3, :3].contiguous(), T[:3, 3].contiguous()


class SurfelFusion:
    """Fuses measurements into a :class:`SurfelMap` (EF's update); buffers are sized per camera once."""

    def __init__(self, intrinsics: Intrinsics, fusion: FusionConfig, map_config: MapConfig, device: str | torch.device = "cpu") -> None:
        self.intrinsics = intrinsics
        self.cfg = fusion
        self.map_cfg = map_config
        self.device = torch.device(device)
        h, w = intrinsics.height, intrinsics.width
        # Per index-map-pixel accumulators, one plane per sum: [sum a (all), sum a (radius ok),
        # a*pos(3), a*normal(3), a*rgb(3), a*radius] x H*W. Planes, because twelve 1-D index_adds
        # and a memset take about half the CPU time of one row-wise (H*W, 12) index_add and a fill
        # of the touched rows (measured in isolation; the whole fusion step gains about 2 %).
        self._acc = torch.zeros((12, h * w), dtype=torch.float32, device=self.device)
        rng = torch.arange(-fusion.assoc_window, fusion.assoc_window + 1, device=self.device)
        ov, ou = torch.meshgrid(rng, rng, indexing="ij")
        self._ou = ou.reshape(-1)
        self._ov = ov.reshape(-1)
        self._cos_normal = math.cos(math.radians(fusion.assoc_normal_angle_deg))
        # Unit viewing ray of every pixel, 3 x H*W planes (the measurement rays of association).
        self._ray_unit = unit_ray_planes(intrinsics, self.device).reshape(3, -1)

    def _pixel_table(self, surfel_map: SurfelMap, index: torch.Tensor, R_wc: torch.Tensor, t_wc: torch.Tensor) -> torch.Tensor:
        """6 x (H*W + 1) float32: per index-map pixel the camera-frame centre (rows 0-2) and normal
        (rows 3-5) of its surfel. Empty pixels, and the extra last column that slot -1 reads, hold
        a centre far away (every depth test fails) and a zero normal. Built once per frame, so the
        association tests read a small table instead of transforming every candidate."""
        n_pix = index.numel()
        table = torch.zeros((6, n_pix + 1), dtype=torch.float32, device=index.device)
        table[:3] = _FAR
        hit = torch.nonzero(index >= 0).squeeze(1)
        rows = index.index_select(0, hit)
        R_cw = R_wc.T
        # p_c = R_wc^T p_w - R_wc^T t_wc, n_c = R_wc^T n_w, as 3 x P planes.
        table[:3].index_copy_(1, hit, rigid_planes(R_cw, -(R_cw @ t_wc), surfel_map.position.index_select(0, rows)))
        table[3:].index_copy_(1, hit, torch.mm(R_cw, surfel_map.normal.index_select(0, rows).T))
        return table

    def _compatible(self, cand: torch.Tensor, v_q, n_q, ray, tol):
        """Association test of candidates ``cand`` (6 x ... columns of :meth:`_pixel_table`) with
        measurements (camera-frame vertex, normal and unit ray as 3 x ... planes, depth tolerance
        ..., broadcast against the candidates). Returns (ok, squared distance of the surfel centre
        to the measurement ray)."""
        px, py, pz, nx, ny, nz = cand
        close = (pz - v_q[2]).abs() < tol
        aligned = (nx * n_q[0] + ny * n_q[1] + nz * n_q[2]) > self._cos_normal
        along = px * ray[0] + py * ray[1] + pz * ray[2]
        perp2 = px * px + py * py + pz * pz - along * along
        return close & aligned, perp2

    def _fill_slots(self, index: torch.Tensor, table: torch.Tensor) -> torch.Tensor:
        """(H*W,) int64: for every pixel of the flat index map, the index-map pixel ("slot") of its
        candidate surfel: its own where a surfel projects there, else the nearest-depth surfel of
        its (2 w + 1)^2 window (-1 where the window is empty). One window minimum, no per-pixel loop."""
        h, w = self.intrinsics.height, self.intrinsics.width
        k = self.cfg.assoc_window
        has = index >= 0
        if k == 0:
            return torch.where(has, torch.arange(h * w, device=index.device), torch.full_like(index, -1))
        # Camera-frame depth of each pixel's surfel (inf where none).
        z = torch.where(has, table[2, : h * w], float("inf"))
        arg, found = window_argmin(z, h, w, k)
        slots = torch.where(has, torch.arange(h * w, device=index.device), arg)
        return torch.where(found | has, slots, torch.full_like(slots, -1))

    def fuse(
        self,
        surfel_map: SurfelMap,
        meas: Measurement,
        T_wc: np.ndarray,
        frame: int,
        active: torch.Tensor | None = None,
    ) -> dict:
        """Fuse ``meas`` taken at pose ``T_wc`` (camera-to-world) as frame number ``frame``.

        active: (N,) bool of the surfels fusion may associate with (EF: the active area); None = all.
        Returns stats: ``fused`` (surfels updated), ``new`` (surfels added), ``assoc_pixels``, and
        ``index`` (the HxW index map used, valid for the map *before* the new surfels were added;
        new rows are appended, so it stays valid after).
        """
        cfg = self.cfg
        h, w = self.intrinsics.height, self.intrinsics.width
        dev = surfel_map.device
        R_wc, t_wc = _pose_tensors(T_wc, dev)
        index = render_index(surfel_map, T_wc, self.intrinsics, mask=active).view(-1)

        q = torch.nonzero(meas.valid.view(-1)).squeeze(1)  # valid measurement pixels
        v_q = meas.vertex.view(-1, 3).index_select(0, q)
        n_q = meas.normal.view(-1, 3).index_select(0, q)
        z_q = v_q[:, 2]
        # The measurements in the world frame, as 3 x Q planes (both updates and new surfels use them).
        P_w = rigid_planes(R_wc, t_wc, v_q)
        N_w = torch.mm(R_wc, n_q.T)

        matched_slot = torch.full_like(q, -1)
        n_fused = 0
        if len(surfel_map) > 0 and q.numel() > 0:
            tol = cfg.assoc_depth_abs + cfg.assoc_depth_rel * z_q
            # Stage 1: the surfel that owns the measurement's own pixel (nearly always the nearest
            # to its ray) or, where no surfel centre projects (about half the pixels of a point
            # render at the map's own density), the frontmost surfel of the window. Stage 2, only
            # for pixels that failed: the rest of the window.
            table = self._pixel_table(surfel_map, index, R_wc, t_wc)
            empty_col = index.numel()  # the table's far column, read by slot -1
            own_slot = self._fill_slots(index, table).index_select(0, q)
            own = table.index_select(1, torch.where(own_slot >= 0, own_slot, empty_col))
            vq_t, nq_t = v_q.T, n_q.T  # 3 x Q planes (views)
            ray_t = self._ray_unit.index_select(1, q)
            ok0 = self._compatible(own, vq_t, nq_t, ray_t, tol)[0]
            matched_slot = torch.where(ok0, own_slot, matched_slot)
            # A pixel whose window holds no surfel at all (own_slot -1: new surface) has nothing
            # to search.
            rest = torch.nonzero(~ok0 & (own_slot >= 0)).squeeze(1)
            if rest.numel() > 0 and self._ou.numel() > 1:
                qr = q.index_select(0, rest)
                centre = (self._ou == 0) & (self._ov == 0)
                ou, ov = self._ou[~centre], self._ov[~centre]
                cu = (qr[:, None] % w + ou[None, :]).clamp_(0, w - 1)
                cv = (qr[:, None] // w + ov[None, :]).clamp_(0, h - 1)
                slot = cv * w + cu  # (F, K-1) index-map pixels of the candidates
                cand = table.index_select(1, slot.view(-1)).view(6, *slot.shape)
                ok, perp2 = self._compatible(
                    cand, vq_t.index_select(1, rest)[:, :, None], nq_t.index_select(1, rest)[:, :, None],
                    ray_t.index_select(1, rest)[:, :, None], tol.index_select(0, rest)[:, None],
                )
                score = torch.where(ok, perp2, torch.full_like(perp2, float("inf")))
                best_score, best_k = score.min(dim=1)
                got_r = torch.isfinite(best_score)
                matched_slot[rest] = torch.where(got_r, slot.gather(1, best_k[:, None]).squeeze(1), matched_slot.index_select(0, rest))
            got = matched_slot >= 0

            mi = torch.nonzero(got).squeeze(1)
            if mi.numel() > 0:
                s = matched_slot.index_select(0, mi)
                rows_of_s = index.index_select(0, s)
                a = meas.confidence.view(-1).index_select(0, q.index_select(0, mi))
                r_new = meas.radius.view(-1).index_select(0, q.index_select(0, mi))
                r_old = surfel_map.radius.index_select(0, rows_of_s)
                a_ok = torch.where(r_new <= (1.0 + cfg.radius_delta) * r_old, a, torch.zeros_like(a))
                rgb = meas.color.view(-1, 3).index_select(0, q.index_select(0, mi))
                vals = torch.empty((12, mi.numel()), dtype=torch.float32, device=dev)
                vals[0] = a
                vals[1] = a_ok
                torch.mul(P_w.index_select(1, mi), a_ok, out=vals[2:5])
                torch.mul(N_w.index_select(1, mi), a_ok, out=vals[5:8])
                torch.mul(rgb.T, a_ok, out=vals[8:11])
                torch.mul(r_new, a_ok, out=vals[11])
                # The accumulator is all zeros between calls (one memset resets it: cheaper than
                # filling the touched slots). Sums run in measurement order, as a row-wise add's.
                acc = self._acc
                for k in range(12):
                    acc[k].index_add_(0, s, vals[k])
                slots = torch.nonzero(acc[0] > 0).squeeze(1)  # confidences are > 0
                rows = index.index_select(0, slots)
                A = acc.index_select(1, slots).T  # S x 12 (a view of the gathered planes)
                acc.zero_()
                c = surfel_map.confidence.index_select(0, rows)
                w_ok = A[:, 1]
                denom = (c + w_ok)[:, None]
                # Surfels whose every measurement was too coarse (w_ok = 0) keep their geometry
                # and colour bit for bit; a where per channel is much cheaper than boolean-mask
                # gathers of the updated rows.
                upd = (w_ok > 0)[:, None]
                old = surfel_map.position.index_select(0, rows)
                pos = torch.where(upd, (c[:, None] * old + A[:, 2:5]) / denom, old)
                old = surfel_map.normal.index_select(0, rows)
                nrm = c[:, None] * old + A[:, 5:8]
                nrm = torch.where(upd, nrm / nrm.norm(dim=1, keepdim=True).clamp(min=1e-12), old)
                old = surfel_map.color.index_select(0, rows)
                col = torch.where(upd, (c[:, None] * old + A[:, 8:11]) / denom, old)
                old = surfel_map.radius.index_select(0, rows)
                rad = torch.where(upd[:, 0], (c * old + A[:, 11]) / denom[:, 0], old)
                surfel_map.position.index_copy_(0, rows, pos)
                surfel_map.normal.index_copy_(0, rows, nrm)
                surfel_map.color.index_copy_(0, rows, col)
                surfel_map.radius.index_copy_(0, rows, rad)
                surfel_map.confidence.index_copy_(0, rows, c + A[:, 0])
                surfel_map.t.index_fill_(0, rows, int(frame))
                n_fused = int(rows.numel())

        # New surfels where nothing associated (optionally on a sparser grid).
        new_q_mask = matched_slot < 0
        if cfg.new_surfel_stride > 1:
            st = cfg.new_surfel_stride
            new_q_mask &= ((q % w) % st == 0) & ((q // w) % st == 0)
        ni = torch.nonzero(new_q_mask).squeeze(1)
        if ni.numel() > 0:
            qi = q.index_select(0, ni)
            surfel_map.append(
                position=P_w.index_select(1, ni).T,
                normal=N_w.index_select(1, ni).T,
                color=meas.color.view(-1, 3).index_select(0, qi),
                radius=meas.radius.view(-1).index_select(0, qi),
                confidence=meas.confidence.view(-1).index_select(0, qi),
                t0=int(frame),
            )
        return {"fused": n_fused, "new": int(ni.numel()), "assoc_pixels": int(q.numel() - ni.numel()), "index": index.view(h, w)}


def free_space_mask(
    surfel_map: SurfelMap,
    index: torch.Tensor,
    meas: Measurement,
    T_wc: np.ndarray,
    frame: int,
    fusion: FusionConfig,
    map_config: MapConfig,
) -> torch.Tensor:
    """(N,) bool: unstable surfels seen in ``index`` (an HxW index map at pose T_wc) that lie in front
    of the measured depth by more than ``free_space_margin + free_space_rel * z``: the sensor sees
    through them, so they are outliers (EF removes such surfels while cleaning)."""
    dev = surfel_map.device
    out = torch.zeros(len(surfel_map), dtype=torch.bool, device=dev)
    flat = index.reshape(-1)
    z_meas = meas.vertex[..., 2].reshape(-1)
    pix = torch.nonzero((flat >= 0) & meas.has_depth.reshape(-1)).squeeze(1)
    if pix.numel() == 0:
        return out
    rows = flat.index_select(0, pix)
    R_wc, t_wc = _pose_tensors(T_wc, dev)
    z_s = (surfel_map.position.index_select(0, rows) - t_wc) @ R_wc[:, 2]  # camera-frame z only
    zm = z_meas.index_select(0, pix)
    ahead = z_s < zm - (fusion.free_space_margin + fusion.free_space_rel * zm)
    unstable = surfel_map.confidence.index_select(0, rows) < map_config.confidence_threshold
    # Surfels this frame just confirmed (associated) are not outliers whatever pixel they own.
    stale = surfel_map.t.index_select(0, rows) < int(frame)
    out[rows[ahead & unstable & stale]] = True
    return out


def unstable_mask(surfel_map: SurfelMap, frame: int, map_config: MapConfig) -> torch.Tensor:
    """(N,) bool: surfels still below the confidence threshold more than ``unstable_window`` frames
    after their creation (EF's removal of unconfirmed surfels)."""
    return (surfel_map.confidence < map_config.confidence_threshold) & (surfel_map.t0 < int(frame) - map_config.unstable_window)


def clean_map(
    surfel_map: SurfelMap,
    frame: int,
    map_config: MapConfig,
    fusion: FusionConfig,
    meas: Measurement | None = None,
    index: torch.Tensor | None = None,
    T_wc: np.ndarray | None = None,
    extra: torch.Tensor | None = None,
    on_remap=None,
) -> int:
    """Remove unstable surfels past their window and (if enabled and ``meas``/``index``/``T_wc`` are
    given) unstable surfels in free space, and the surfels of ``extra`` ((N,) bool, e.g. stable
    ones in free space, :mod:`surfels.free_space`). Returns the number removed. Compacts every channel;
    ``on_remap``, when given, is called with the removal's old -> new row map (holders of rows follow it)."""
    if len(surfel_map) == 0:
        return 0
    drop = unstable_mask(surfel_map, frame, map_config)
    if extra is not None:
        drop |= extra
    if fusion.free_space_removal and meas is not None and index is not None and T_wc is not None:
        drop |= free_space_mask(surfel_map, index, meas, T_wc, frame, fusion, map_config)
    n = int(drop.sum())
    if n:
        remap = surfel_map.remove(drop)
        if on_remap is not None:
            on_remap(remap)
    return n
