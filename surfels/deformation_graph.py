"""Embedded deformation graph (Sumner, Schmid and Pauly, SIGGRAPH 2007), as ElasticFusion uses it
to close loops (Whelan et al. 2015, sec. 3.4-3.5).

Nodes are sampled from the map. Node ``j`` has a position ``g_j`` (world frame, metres), an affine
matrix ``A_j`` (3x3, ideally a rotation) and a translation ``t_j`` (metres). A point ``v`` is
influenced by its ``k`` nodes ``N(v)`` (k = 4 as in the paper) and moves to

    phi(v) = sum_j w_j(v) [A_j (v - g_j) + g_j + t_j],      n' = normalise(sum_j w_j(v) A_j^-T n),

with ``w_j(v) = (1 - |v - g_j| / d_max)^2`` normalised to sum 1, ``d_max`` being the distance to
the (k+1)-th nearest node (Sumner et al., eq. 3).

Which nodes influence a surfel follows ElasticFusion: nodes are ordered by the time their surfel
was created, each node is connected to its neighbours in that order, and a surfel takes its ``k``
spatially nearest nodes among a window of nodes nearest to it *in time*. So a surface mapped at the
start of a loop and the same surface mapped again at its end are moved by different nodes: the
deformation can pull the new copy onto the old one.

The parameters are found by Gauss-Newton on

    E = w_rot E_rot + w_reg E_reg + w_con E_con

- ``E_rot = sum_j |A_j^T A_j - I|`` (rigidity: the six independent entries of ``A^T A - I``),
- ``E_reg = sum_j sum_{k in graph(j)} |A_j (g_k - g_j) + g_j + t_j - (g_k + t_k)|^2`` (smoothness),
- ``E_con = sum_p |phi(s_p) - d_p|^2`` (constraints: source point ``s_p`` must move to ``d_p``;
  ``s_p = d_p`` pins a point in place),

with ElasticFusion's weights (1, 10, 100). The Jacobian is sparse (each residual reads at most
``k`` nodes) and every Gauss-Newton step solves its normal equations with
``scipy.sparse.linalg.spsolve``; nothing dense of the size of the graph is formed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import torch


@dataclass
class DeformationGraphConfig:
    """Sampling, connectivity and optimisation of the deformation graph."""

    # Nodes sampled from the map per closure (evenly over the surfels ordered by creation time).
    # ElasticFusion samples its graph from the map each time in the same way; a few hundred nodes
    # cover a room at ~10-20 cm spacing, which bends with the drift of a hand-held loop (drift
    # varies over metres, not centimetres) and keeps the solve to a few milliseconds.
    num_nodes: int = 300
    # Nodes that influence each surfel (Sumner et al. and ElasticFusion: 4).
    k: int = 4
    # A surfel picks its k nodes among this many nodes nearest to it in creation time
    # (ElasticFusion's temporal window); must exceed k.
    time_window: int = 16
    # Graph edges: each node is connected to this many neighbours on each side in time order.
    graph_neighbours: int = 2
    # Energy weights (ElasticFusion: rotation 1, regularisation 10, constraints 100).
    weight_rot: float = 1.0
    weight_reg: float = 10.0
    weight_con: float = 100.0
    # Gauss-Newton iterations (the energy is quadratic but for E_rot; 3-5 converge).
    iterations: int = 5
    # Levenberg damping added to the normal equations' diagonal (keeps nodes that no constraint
    # reaches, through their graph neighbours only, well defined).
    damping: float = 1.0e-6

    def __post_init__(self) -> None:
        if self.k < 1:
            raise ValueError(f"DeformationGraphConfig.k must be >= 1, got {self.k}")
        if self.time_window <= self.k:
            raise ValueError(f"DeformationGraphConfig.time_window must exceed k={self.k}, got {self.time_window}")
        if self.num_nodes < self.k + 1:
            raise ValueError(f"DeformationGraphConfig.num_nodes must be >= k + 1 = {self.k + 1}, got {self.num_nodes}")


# The six independent entries of A^T A - I: (column a, column b) pairs.
_ROT_PAIRS = ((0, 1), (0, 2), (1, 2), (0, 0), (1, 1), (2, 2))


class DeformationGraph:
    """A deformation graph over world-frame points with creation times.

    positions: (N, 3) points the nodes are sampled from (world frame, metres).
    times: (N,) their creation times (e.g. the map's ``t0``, frames).
    """

    def __init__(self, positions: np.ndarray, times: np.ndarray, config: DeformationGraphConfig | None = None) -> None:
        self.config = config or DeformationGraphConfig()
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        tim = np.asarray(times, dtype=np.int64).reshape(-1)
        if len(pos) != len(tim):
            raise ValueError(f"DeformationGraph: {len(pos)} positions but {len(tim)} times")
        if len(pos) < self.config.k + 1:
            raise ValueError(f"DeformationGraph: needs at least k + 1 = {self.config.k + 1} points, got {len(pos)}")
        order = np.argsort(tim, kind="stable")
        m = min(self.config.num_nodes, len(pos))
        pick = order[np.round(np.linspace(0, len(pos) - 1, m)).astype(np.int64)]
        self.node_positions = pos[pick].copy()
        """(M, 3) node positions g_j, world frame, metres, ordered by time."""
        self.node_times = tim[pick].copy()
        """(M,) node creation times, ascending."""
        self.A = np.tile(np.eye(3), (m, 1, 1))
        """(M, 3, 3) node affine matrices (identity = no deformation)."""
        self.t = np.zeros((m, 3))
        """(M, 3) node translations, metres."""
        off = [o for o in range(-self.config.graph_neighbours, self.config.graph_neighbours + 1) if o != 0]
        j = np.repeat(np.arange(m), len(off))
        kk = j + np.tile(off, m)
        keep = (kk >= 0) & (kk < m)
        self.edges = np.stack([j[keep], kk[keep]], axis=1)
        """(E, 2) directed graph edges (j, k) between neighbours in time order."""
        self.final_constraint_error = float("nan")
        """RMS distance (metres) of the constrained points from their destinations after optimise."""

    def __len__(self) -> int:
        return len(self.node_positions)

    # ------------------------------------------------------------------------------------------

    def influence(self, points: torch.Tensor | np.ndarray, times: torch.Tensor | np.ndarray | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """The k nodes of each point and their weights: ((P, k) int64 node indices, (P, k) float32
        weights summing to 1), as torch tensors on the points' device.

        times: (P,) creation times; each point takes its k spatially nearest among the
        ``time_window`` nodes nearest in time. None: the k nearest among all nodes (for points
        without a time, e.g. an object's anchor)."""
        cfg = self.config
        pts = torch.as_tensor(points, dtype=torch.float32)
        dev = pts.device
        g = torch.as_tensor(self.node_positions, dtype=torch.float32, device=dev)
        m = len(g)
        k = min(cfg.k, m - 1)
        if times is None:
            cand = torch.arange(m, device=dev).expand(len(pts), m)
        else:
            w = min(cfg.time_window, m)
            nt = torch.as_tensor(self.node_times, dtype=torch.int64, device=dev)
            tt = torch.as_tensor(times, dtype=torch.int64, device=dev).reshape(-1).contiguous()
            centre = torch.searchsorted(nt, tt)
            start = (centre - w // 2).clamp(0, m - w)
            cand = start[:, None] + torch.arange(w, device=dev)[None, :]
        d = torch.linalg.vector_norm(pts[:, None, :] - g[cand], dim=2)
        dk, ik = torch.topk(d, k + 1, dim=1, largest=False)
        dmax = dk[:, k : k + 1].clamp(min=1e-9)
        wgt = (1.0 - dk[:, :k] / dmax).clamp(min=0.0) ** 2
        s = wgt.sum(1, keepdim=True)
        # A point equidistant from all its candidates (s = 0) takes them equally.
        wgt = torch.where(s > 1e-12, wgt / s.clamp(min=1e-12), torch.full_like(wgt, 1.0 / k))
        return torch.gather(cand, 1, ik[:, :k]), wgt

    def deform(self, points: torch.Tensor | np.ndarray, times=None, normals: torch.Tensor | np.ndarray | None = None,
               influence: tuple[torch.Tensor, torch.Tensor] | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """phi(points) (P, 3) float32 and the deformed unit normals (or None), as torch tensors.

        times: as in :meth:`influence`; influence: a precomputed :meth:`influence` result."""
        pts = torch.as_tensor(points, dtype=torch.float32)
        dev = pts.device
        idx, w = influence if influence is not None else self.influence(pts, times)
        g = torch.as_tensor(self.node_positions, dtype=torch.float32, device=dev)
        A = torch.as_tensor(self.A, dtype=torch.float32, device=dev)
        t = torch.as_tensor(self.t, dtype=torch.float32, device=dev)
        gj = g[idx]  # P x k x 3
        moved = torch.einsum("pkab,pkb->pka", A[idx], pts[:, None, :] - gj) + gj + t[idx]
        out = (w[..., None] * moved).sum(1)
        n_out = None
        if normals is not None:
            n = torch.as_tensor(normals, dtype=torch.float32, device=dev)
            Ait = torch.linalg.inv(torch.as_tensor(self.A, dtype=torch.float64)).transpose(1, 2).to(torch.float32).to(dev)
            nn = (w[..., None] * torch.einsum("pkab,pb->pka", Ait[idx], n)).sum(1)
            n_out = nn / torch.linalg.vector_norm(nn, dim=1, keepdim=True).clamp(min=1e-12)
        return out, n_out

    def deform_poses(self, poses: np.ndarray, times: np.ndarray | None) -> np.ndarray:
        """(F, 4, 4) camera poses T_wc moved with the graph: the centre as a point, the rotation by
        the weighted mean of its nodes' A_j projected onto SO(3) (SVD)."""
        P = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        if len(P) == 0:
            return P.copy()
        idx, w = self.influence(P[:, :3, 3], times)
        idx, w = idx.cpu().numpy(), w.cpu().numpy().astype(np.float64)
        centres, _ = self.deform(P[:, :3, 3], influence=(torch.as_tensor(idx), torch.as_tensor(w, dtype=torch.float32)))
        M = np.einsum("pk,pkab->pab", w, self.A[idx])
        U, _, Vt = np.linalg.svd(M)
        R = U @ Vt
        R[np.linalg.det(R) < 0] *= -1.0  # never a reflection
        out = P.copy()
        out[:, :3, :3] = R @ P[:, :3, :3]
        out[:, :3, 3] = centres.double().numpy()
        return out

    # ------------------------------------------------------------------------------------------

    def optimise(self, sources: np.ndarray, destinations: np.ndarray, source_times: np.ndarray | None) -> float:
        """Fit the node parameters so that ``sources`` (C, 3) move to ``destinations`` (C, 3)
        (world frame, metres; a source equal to its destination is a pin), by Gauss-Newton on
        E_rot, E_reg and E_con. Returns the RMS constraint error after the fit (metres), also
        kept in :attr:`final_constraint_error`."""
        cfg = self.config
        src = np.asarray(sources, dtype=np.float64).reshape(-1, 3)
        dst = np.asarray(destinations, dtype=np.float64).reshape(-1, 3)
        if src.shape != dst.shape:
            raise ValueError(f"DeformationGraph.optimise: {len(src)} sources but {len(dst)} destinations")
        m = len(self)
        idx, w = self.influence(src, source_times)
        idx, w = idx.cpu().numpy(), w.cpu().numpy().astype(np.float64)
        g = self.node_positions
        n_var = 12 * m  # per node: A row-major (9), then t (3)
        a_col = lambda j, r, c: 12 * j + 3 * r + c  # noqa: E731 (index of A_j[r, c])
        t_col = lambda j, r: 12 * j + 9 + r  # noqa: E731

        # Constant parts of the Jacobian (E_reg and E_con are linear in the parameters).
        ej, ek = self.edges[:, 0], self.edges[:, 1]
        e_vec = g[ek] - g[ej]  # E x 3
        n_e = len(ej)
        rows, cols, vals = [], [], []
        sr, sc = np.sqrt(cfg.weight_reg), np.sqrt(cfg.weight_con)
        base = 6 * m
        for r in range(3):
            rr = base + 3 * np.arange(n_e) + r
            for c in range(3):
                rows.append(rr); cols.append(a_col(ej, r, c)); vals.append(sr * e_vec[:, c])
            rows.append(rr); cols.append(t_col(ej, r)); vals.append(np.full(n_e, sr))
            rows.append(rr); cols.append(t_col(ek, r)); vals.append(np.full(n_e, -sr))
        base_c = base + 3 * n_e
        n_c, k = idx.shape
        rel = src[:, None, :] - g[idx]  # C x k x 3
        for r in range(3):
            rr = np.repeat(base_c + 3 * np.arange(n_c) + r, k)
            for c in range(3):
                rows.append(rr); cols.append(a_col(idx, r, c).reshape(-1)); vals.append(sc * (w * rel[:, :, c]).reshape(-1))
            rows.append(rr); cols.append(t_col(idx, r).reshape(-1)); vals.append(sc * w.reshape(-1))
        lin_rows, lin_cols, lin_vals = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
        n_res = base_c + 3 * n_c
        J_lin = sp.csr_matrix((lin_vals, (lin_rows, lin_cols)), shape=(n_res, n_var))
        sw = np.sqrt(cfg.weight_rot)
        jm = np.arange(m)

        x = np.concatenate([self.A.reshape(m, 9), self.t], axis=1).reshape(-1)
        for _ in range(max(1, cfg.iterations)):
            A = x.reshape(m, 12)[:, :9].reshape(m, 3, 3)
            t = x.reshape(m, 12)[:, 9:]
            # Residuals.
            r_rot = np.stack([np.einsum("ja,ja->j", A[:, :, a], A[:, :, b]) - (1.0 if a == b else 0.0) for a, b in _ROT_PAIRS], 1)
            r_reg = np.einsum("jab,jb->ja", A[ej], e_vec) + g[ej] + t[ej] - g[ek] - t[ek]
            phi = (w[..., None] * (np.einsum("pkab,pkb->pka", A[idx], rel) + g[idx] + t[idx])).sum(1)
            r_con = phi - dst
            res = np.concatenate([sw * r_rot.reshape(-1), sr * r_reg.reshape(-1), sc * r_con.reshape(-1)])
            # E_rot Jacobian at the current A: d(c_a . c_b)/dA[r, a] = A[r, b] and /dA[r, b] = A[r, a].
            rr_, cc_, vv_ = [], [], []
            for q, (a, b) in enumerate(_ROT_PAIRS):
                row = 6 * jm + q
                for r in range(3):
                    if a == b:
                        rr_.append(row); cc_.append(a_col(jm, r, a)); vv_.append(sw * 2.0 * A[:, r, a])
                    else:
                        rr_.append(row); cc_.append(a_col(jm, r, a)); vv_.append(sw * A[:, r, b])
                        rr_.append(row); cc_.append(a_col(jm, r, b)); vv_.append(sw * A[:, r, a])
            J_rot = sp.csr_matrix((np.concatenate(vv_), (np.concatenate(rr_), np.concatenate(cc_))), shape=(n_res, n_var))
            J = (J_lin + J_rot).tocsc()
            H = (J.T @ J + cfg.damping * sp.identity(n_var, format="csc")).tocsc()
            dx = spla.spsolve(H, -(J.T @ res))
            x = x + dx
            if float(np.abs(dx).max()) < 1e-9:
                break
        xm = x.reshape(m, 12)
        self.A = xm[:, :9].reshape(m, 3, 3).copy()
        self.t = xm[:, 9:].copy()
        phi = (w[..., None] * (np.einsum("pkab,pkb->pka", self.A[idx], rel) + g[idx] + self.t[idx])).sum(1)
        self.final_constraint_error = float(np.sqrt(np.mean(np.sum((phi - dst) ** 2, axis=1)))) if len(dst) else 0.0
        return self.final_constraint_error

    # ------------------------------------------------------------------------------------------

    def state_dict(self) -> dict:
        """Plain numpy values of the graph (nodes, parameters, edges)."""
        return {"node_positions": self.node_positions.copy(), "node_times": self.node_times.copy(), "A": self.A.copy(),
                "t": self.t.copy(), "edges": self.edges.copy(), "final_constraint_error": float(self.final_constraint_error)}

    @classmethod
    def from_state_dict(cls, state: dict, config: DeformationGraphConfig | None = None) -> "DeformationGraph":
        """A graph restored from :meth:`state_dict`."""
        g = cls.__new__(cls)
        g.config = config or DeformationGraphConfig()
        g.node_positions = np.asarray(state["node_positions"], np.float64)
        g.node_times = np.asarray(state["node_times"], np.int64)
        g.A = np.asarray(state["A"], np.float64)
        g.t = np.asarray(state["t"], np.float64)
        g.edges = np.asarray(state["edges"], np.int64)
        g.final_constraint_error = float(state["final_constraint_error"])
        m = len(g.node_positions)
        if g.A.shape != (m, 3, 3) or g.t.shape != (m, 3) or g.node_times.shape != (m,):
            raise ValueError(f"DeformationGraph state: A {g.A.shape}, t {g.t.shape}, node_times {g.node_times.shape} "
                             f"do not fit {m} nodes")
        return g
