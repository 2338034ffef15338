"""Per-surfel semantic label fusion: the Bayesian update of eq. 16 and the lambda weight of
eq. 17-18 (paper §3.5).

Label vocabulary
----------------
Labels 0..79 are the COCO-80 classes (``detection.vocabulary.COCO80`` order), label 80 is
background: ``NUM_LABELS = 81``.

Storage: a compact top-k distribution (bytes per surfel)
--------------------------------------------------------
Each surfel keeps ``k`` explicit (label, probability) pairs; the remaining mass
``r = 1 - sum(p)`` is spread evenly over the ``81 - n_explicit`` other labels. Every likelihood the
labeller applies has the same shape (one label with mass ``a``, the 80 others ``(1 - a) / 80``
each), so the product of the two stays "explicit entries + a uniform rest" and the update is
exact as long as a surfel has seen at most ``k`` distinct labels; beyond that the least probable
explicit entry is folded into the uniform rest. Per surfel:

=================  ==========================  ===========
channel            dtype / shape               bytes
=================  ==========================  ===========
``label_ids``      uint8 (k,), 255 = empty     k
``label_probs``    float16 (k,)                2k
``label_instance`` int32 (1,), 0 = none        4
``label_lambda``   float16 (1,)                2
``label_top``      uint8 (1,), 255 = none      1
``label_top_p``    float16 (1,)                2
=================  ==========================  ===========

``3k + 9`` bytes: 21 bytes at the default k = 4, against 81 x 2 + 9 = 171 bytes for a dense
float16 distribution (1 M surfels: 21 MB instead of 171 MB). ``label_top`` / ``label_top_p`` cache
the most probable label and its probability (rewritten by every update), so segmentation by
reprojection is three gathers per pixel. All arithmetic runs in float32.

Likelihood P(O = l | I_k) (eq. 16)
----------------------------------
- an object surfel of a box of class c with detector score s: ``a = clip(s)`` for label c and
  ``(1 - a) / 80`` for each of the other 80 labels (background included): from a uniform prior
  one observation gives P(c) = a, the detector's own confidence;
- a surfel inside the box but outside the object: ``a = background_evidence`` for label 80 and
  ``(1 - a) / 80`` for each class.

Lambda (eq. 17-18), the reading implemented here
------------------------------------------------
Eq. 18 keeps a per-surfel weight: ``lambda <- lambda * (1 + theta)`` when the frame's label equals
the surfel's label before the update (its argmax; "match") and ``lambda * (1 - theta)`` otherwise
("mismatch"); a surfel with no label yet (no explicit entry above the uniform share) neither
matches nor mismatches and keeps its lambda (1 at creation). Lambda is clamped to
``[lambda_min, lambda_max]``: the paper's unclamped product would reach 0 (or infinity) after a few
dozen frames and freeze the surfel for ever.

Eq. 17 then scales one label's probability by lambda: ``P(l) <- lambda * P(l)`` after the Bayesian
product of eq. 16, followed by the normalisation (the constant Z of eq. 16). Which label is
``lambda_target``:

- ``"new"`` (default): the label this frame reports. A match reinforces it (faster
  convergence); a mismatch damps the contradicting evidence by up to (1 - theta) -- the surfel
  resists a single wrong detection, while persistent contradiction still wins because the clamped
  lambda cannot cancel a likelihood ratio above 1 / lambda_min.
- ``"old"``: the surfel's label before the update ("the probability increases [on a match] and vice
  versa" read literally about the history label): a mismatch weakens the history label.

Everything is vectorised over the updated surfels (numpy on the gathered rows, see
``fuse_observations``); rows passed to one call must be unique. Explicit entries are stored by
decreasing probability; entries of exactly equal probability keep their slot order (a stable
sort), so which of two equally probable labels is folded into the rest when a surfel has seen
more than k labels is deterministic.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
import torch

from detection.vocabulary import COCO80
from objectfusion.labelling.config import LabellingConfig

NUM_CLASSES = len(COCO80)
BACKGROUND = NUM_CLASSES
NUM_LABELS = NUM_CLASSES + 1
EMPTY_ID = 255


def bytes_per_surfel(top_k: int) -> int:
    """Bytes of label state per surfel for ``top_k`` explicit entries (see module docstring)."""
    return 3 * top_k + 9


@dataclass
class LabelState:
    """Per-surfel label channels (torch tensors, rows aligned with the surfels).

    ids:      (N, k) uint8 explicit label ids (0..79 classes, 80 background), 255 = empty slot.
    probs:    (N, k) float16 probabilities of the explicit labels (0 in empty slots).
    instance: (N, 1) int32 target (instance) id, 0 = none.
    lam:      (N, 1) float16 lambda weight of eq. 17-18 (1 at creation).
    top:      (N, 1) uint8 cached most probable label, 255 = none (no label beats the uniform share).
    top_p:    (N, 1) float16 cached probability of ``top`` (0 for none).

    The tensors may be views of the surfel map's channels: updates write through.
    """

    ids: torch.Tensor
    probs: torch.Tensor
    instance: torch.Tensor
    lam: torch.Tensor
    top: torch.Tensor
    top_p: torch.Tensor

    @staticmethod
    def empty(n: int, top_k: int = 4) -> "LabelState":
        """State of ``n`` fresh surfels: no explicit label (uniform), no instance, lambda 1."""
        return LabelState(
            ids=torch.full((n, top_k), EMPTY_ID, dtype=torch.uint8),
            probs=torch.zeros((n, top_k), dtype=torch.float16),
            instance=torch.zeros((n, 1), dtype=torch.int32),
            lam=torch.ones((n, 1), dtype=torch.float16),
            top=torch.full((n, 1), EMPTY_ID, dtype=torch.uint8),
            top_p=torch.zeros((n, 1), dtype=torch.float16),
        )

    def __post_init__(self) -> None:
        n, k = self.ids.shape
        if self.ids.dtype != torch.uint8 or self.probs.shape != (n, k):
            raise ValueError(f"LabelState: ids must be (N,k) uint8 and probs (N,k), got {tuple(self.ids.shape)} "
                             f"{self.ids.dtype} and {tuple(self.probs.shape)}")
        for name in ("instance", "lam", "top", "top_p"):
            if tuple(getattr(self, name).shape) != (n, 1):
                raise ValueError(f"LabelState: {name} must be (N,1) for N={n}, got {tuple(getattr(self, name).shape)}")

    @property
    def n(self) -> int:
        return int(self.ids.shape[0])

    @property
    def top_k(self) -> int:
        return int(self.ids.shape[1])


def _rest_mass(p: torch.Tensor, floor: float, n_rest: torch.Tensor) -> torch.Tensor:
    """Mass of the non-explicit labels, at least ``floor`` per label (float16 sums can exceed 1)."""
    return torch.maximum(1.0 - p.sum(dim=1), floor * n_rest.to(p.dtype))


def to_dense(ids: torch.Tensor, probs: torch.Tensor, floor: float = 0.0) -> torch.Tensor:
    """(M, 81) float32 distribution from (M, k) explicit ids / probabilities + uniform rest."""
    ids_l = ids.long()
    p = probs.float()
    valid = ids_l != EMPTY_ID
    n_rest = NUM_LABELS - valid.sum(dim=1)
    rest = _rest_mass(p, floor, n_rest)
    u = torch.where(n_rest > 0, rest / n_rest.clamp(min=1).float(), torch.zeros_like(rest))
    dense = u[:, None].expand(-1, NUM_LABELS + 1).clone()
    cols = torch.where(valid, ids_l, torch.full_like(ids_l, NUM_LABELS))  # empty slots -> spare column
    dense.scatter_(1, cols, torch.where(valid, p, torch.zeros_like(p)))
    return dense[:, :NUM_LABELS]


def current_labels(ids: torch.Tensor, probs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Most probable label per row and its probability: ((M,) int64, (M,) float32).

    The label is -1 ("none") when no explicit entry beats the uniform share of the rest mass,
    e.g. for a fresh surfel.
    """
    ids_l = ids.long()
    p = probs.float()
    valid = ids_l != EMPTY_ID
    p = torch.where(valid, p, torch.full_like(p, -1.0))
    best_p, slot = p.max(dim=1)
    label = ids_l.gather(1, slot[:, None])[:, 0]
    n_rest = NUM_LABELS - valid.sum(dim=1)
    rest = _rest_mass(torch.where(valid, probs.float(), torch.zeros_like(p)), 0.0, n_rest)
    u = torch.where(n_rest > 0, rest / n_rest.clamp(min=1).float(), torch.zeros_like(rest))
    has = valid.any(dim=1) & (best_p > u)
    return torch.where(has, label, torch.full_like(label, -1)), torch.where(has, best_p, u)


def _col_sum(x: np.ndarray) -> np.ndarray:
    """Sum over the first axis of (n, M) float32 (one row per explicit slot) with four interleaved
    accumulators (row i into accumulator i mod 4, then ((a0 + a1) + a2) + a3): the association
    torch's CPU row sum uses for short rows, so this numpy port reproduces the earlier torch
    implementation bit for bit. Slots are kept as rows (n, M): numpy reductions over a short last
    axis cost ~10x more than these n - 1 vector additions."""
    acc = []
    for j in range(min(4, len(x))):
        t = x[j]
        for i in range(j + 4, len(x), 4):
            t = t + x[i]
        acc.append(t)
    out = acc[0]
    for t in acc[1:]:
        out = out + t
    return out


def _packed(arr: np.ndarray) -> np.ndarray | None:
    """(N,) view of an (N, w) array with one unsigned integer per row (w x itemsize of 1, 2, 4 or
    8 bytes, rows contiguous), or None. Fancy indexing of whole rows of a 2-D array goes through
    numpy's per-row subspace loop (~10x slower than 1-D indexing of 28 k rows)."""
    if arr.ndim != 2:
        return None
    nbytes = arr.shape[1] * arr.itemsize
    if nbytes not in (1, 2, 4, 8) or arr.strides[1] != arr.itemsize or (arr.shape[0] > 1 and arr.strides[0] % nbytes):
        return None
    return arr.view(np.dtype(f"u{nbytes}"))[:, 0]


def _take_rows(arr: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """arr[rows] for an (N, w) array, through the packed 1-D view when there is one."""
    flat = _packed(arr)
    if flat is None:
        return arr[rows]
    return flat[rows].view(arr.dtype).reshape(len(rows), arr.shape[1])


def _put_rows(arr: np.ndarray, rows: np.ndarray, value: np.ndarray) -> None:
    """arr[rows] = value (cast to arr's dtype), through the packed 1-D view when there is one."""
    value = np.ascontiguousarray(value, dtype=arr.dtype).reshape(len(rows), arr.shape[1])
    flat = _packed(arr)
    if flat is None:
        arr[rows] = value
    else:
        flat[rows] = value.view(flat.dtype)[:, 0]


def _to_f32(x: np.ndarray) -> np.ndarray:
    """float16 -> float32 through torch's vectorised conversion: exact (every half is a float32),
    ~10x cheaper than numpy's element loop on a few 10 k values."""
    return torch.from_numpy(np.ascontiguousarray(x)).float().numpy()


def _to_f16(x: np.ndarray) -> np.ndarray:
    """float32 -> float16 through torch's vectorised conversion: the same IEEE round-to-nearest-
    even as numpy's cast (checked bit for bit on 10 M values, subnormals and overflow to inf
    included; a NaN stays NaN, only its payload bits may differ), ~10x cheaper."""
    return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)).to(torch.float16).numpy()


_LITTLE = sys.byteorder == "little"


def _take_slots(arr: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """arr[rows].T as a contiguous (w, M) array for an (N, w) array (slots as rows). Through the
    packed 1-D view: one 1-D gather of M packed words, then each slot is a shift of them (little-
    endian: slot j is bits [8 j s, 8 (j + 1) s) of the word, s = itemsize), instead of a 2-D
    gather and a transpose of (M, w) (numpy's transposing copy of short rows is slow)."""
    flat = _packed(arr)
    if flat is None or not _LITTLE:
        return np.ascontiguousarray(arr[rows].T)
    word = flat[rows]
    w, bits = arr.shape[1], 8 * arr.itemsize
    out = np.empty((w, len(rows)), dtype=np.dtype(f"u{arr.itemsize}"))
    for j in range(w):
        np.copyto(out[j], word >> np.asarray(bits * j, word.dtype), casting="unsafe")  # truncation keeps the slot's bits
    return out.view(arr.dtype)


def _put_slots(arr: np.ndarray, rows: np.ndarray, value: np.ndarray) -> None:
    """arr[rows] = value.T for an (N, w) array and (w, M) slot rows already of arr's dtype: the
    slots are packed into one word per row by shifts (the inverse of ``_take_slots``)."""
    flat = _packed(arr)
    if flat is None or not _LITTLE:
        arr[rows] = value.T
        return
    w, bits = arr.shape[1], 8 * arr.itemsize
    slots = np.ascontiguousarray(value).view(np.dtype(f"u{arr.itemsize}"))
    word = slots[0].astype(flat.dtype)
    for j in range(1, w):
        word |= slots[j].astype(flat.dtype) << np.asarray(bits * j, flat.dtype)
    flat[rows] = word


def _stable_desc_rank(p: np.ndarray) -> np.ndarray:
    """(n, M) uint8 (n < 256): position of each slot in the stable descending order of its column
    of p (n, M) float32 -- the inverse permutation of ``np.argsort(-p, axis=0, kind="stable")``
    when no value is NaN (ties, -0.0 == 0.0 included, keep slot order: slot i precedes slot j > i
    unless p[j] > p[i]). n (n - 1) / 2 vector comparisons in uint8 (bool viewed as 0 / 1, no
    casts): ~8x cheaper than a sort along a short axis."""
    n = len(p)
    rank = np.zeros(p.shape, dtype=np.uint8)
    one = np.uint8(1)
    for i in range(n):
        for j in range(i + 1, n):
            ahead = (p[i] >= p[j]).view(np.uint8)  # 1: slot i before slot j
            rank[j] += ahead
            rank[i] += one - ahead
    return rank


def _host(t: torch.Tensor) -> np.ndarray | None:
    """Zero-copy numpy view of a CPU tensor (writes go through), None for other devices."""
    return t.detach().numpy() if t.device.type == "cpu" else None


def fuse_observations(
    state: LabelState,
    rows: torch.Tensor,
    labels: torch.Tensor,
    strengths: torch.Tensor,
    cfg: LabellingConfig,
    instance_ids: torch.Tensor | None = None,
) -> None:
    """Fuse one observation per surfel into ``state`` in place (eq. 16, then eq. 18 and 17).

    rows:         (M,) int64 unique surfel rows.
    labels:       (M,) int64 observed label per row (0..79 class, 80 = background).
    strengths:    (M,) float likelihood mass ``a`` of the observed label (the other 80 labels get
                  ``(1 - a) / 80`` each); the caller passes the clipped score or the background
                  evidence.
    instance_ids: (M,) int target id per row (used where the observed label is a class and the
                  posterior agrees with it; a surfel whose posterior becomes background loses its
                  instance), or None to leave instances alone.

    torch tensors or numpy arrays. The arithmetic runs in numpy float32 on the M gathered rows
    (single-threaded: torch's intra-op threads cost far more than they save on a few 10 k rows);
    a CPU state is read and written in place through numpy views, another device's rows are
    copied over and back.
    """
    rows_np = _as_np(rows).astype(np.int64, copy=False).reshape(-1)
    if rows_np.size == 0:
        return
    c = _as_np(labels).astype(np.int64, copy=False).reshape(-1)
    if bool(((c < 0) | (c >= NUM_LABELS)).any()):
        raise ValueError(f"fuse_observations: labels must lie in 0..{NUM_LABELS - 1}")
    # Label ids (0..80, 255 = empty) as int16 from here on: the same comparisons as in int64 at a
    # quarter of the memory traffic on the (k + 1, M) slot arrays.
    c = c.astype(np.int16)
    f32 = np.float32
    a = np.clip(_as_np(strengths).astype(f32, copy=False).reshape(-1), f32(1e-6), f32(1.0 - 1e-6))
    b = (f32(1.0) - a) / f32(NUM_LABELS - 1)
    floor = f32(cfg.probability_floor)
    views = [_host(t) for t in (state.ids, state.probs, state.lam, state.top, state.top_p, state.instance)]
    on_host = all(v is not None for v in views)
    if on_host:
        ids_all, probs_all, lam_all, top_all, _, inst_all = views
        gather = lambda arr: _take_rows(arr, rows_np)  # noqa: E731
        gather_slots = lambda arr: _take_slots(arr, rows_np)  # noqa: E731
    else:
        rows_dev = torch.from_numpy(rows_np).to(state.ids.device)
        gather = lambda t: t[rows_dev].cpu().numpy()  # noqa: E731
        gather_slots = lambda t: np.ascontiguousarray(t[rows_dev].cpu().numpy().T)  # noqa: E731
        ids_all, probs_all, lam_all, top_all, _, inst_all = (
            state.ids, state.probs, state.lam, state.top, state.top_p, state.instance)

    # Slots as rows: (k, M) arrays, so that every per-surfel reduction is a few vector ops.
    ids = gather_slots(ids_all).astype(np.int16)  # (k, M); empty slots hold id 255 and probability 0
    valid = ids != EMPTY_ID
    p = _to_f32(gather_slots(probs_all))
    n_rest = (NUM_LABELS - valid.sum(axis=0)).astype(f32)
    rest = np.maximum(f32(1.0) - _col_sum(p), floor * n_rest)
    u = rest / np.maximum(n_rest, f32(1.0))

    # The surfel's label before this frame (-1: none), for eq. 18 (cached by the last update).
    old_label = gather(top_all).reshape(-1).astype(np.int16)
    old_label[old_label == EMPTY_ID] = -1

    # eq. 16: prior x likelihood (explicit entries, the new entry for c, and the uniform rest).
    match = ids == c
    has_c = match.any(axis=0)
    p_new = p * np.where(match, a, b)
    u_c = np.where(has_c, f32(0.0), u)  # prior of c when it is not explicit yet
    cand = u_c * a
    rest_new = np.maximum(rest - u_c, f32(0.0)) * b

    # eq. 18: lambda grows on a label match, shrinks on a mismatch, unchanged without history.
    lam = _to_f32(gather(lam_all).reshape(-1))
    factor = np.where(old_label == c, f32(1.0 + cfg.theta_lambda), f32(1.0 - cfg.theta_lambda))
    lam = np.clip(np.where(old_label >= 0, lam * factor, lam), f32(cfg.lambda_min), f32(cfg.lambda_max))

    # eq. 17: scale the target label's probability by lambda (normalised below).
    if cfg.lambda_target == "new":
        p_new = np.where(match, p_new * lam, p_new)
        cand = cand * lam
    elif cfg.lambda_target == "old":
        p_new = np.where(ids == old_label, p_new * lam, p_new)
    else:
        raise ValueError(f"LabellingConfig.lambda_target: expected 'new' or 'old', got {cfg.lambda_target!r}")

    # Keep the k most probable explicit entries, sorted by decreasing probability (ties keep slot
    # order); the dropped one joins the uniform rest.
    k = state.top_k
    all_p = np.concatenate([p_new, cand[None]], axis=0)
    all_ids = np.concatenate([ids, np.where(has_c, EMPTY_ID, c)[None]], axis=0)
    if np.isnan(all_p).any():  # NaN sorts last in numpy; the rank comparisons would not
        slot = np.ascontiguousarray(np.argsort(-all_p.T, axis=1, kind="stable")[:, :k].T)
        kept_p = np.take_along_axis(all_p, slot, axis=0)
        kept_ids = np.take_along_axis(all_ids, slot, axis=0)
    else:
        # The same order by scattering each slot to its rank: (k + 1) k / 2 comparisons and two
        # flat scatters instead of a sort along a length-5 axis and two take_along_axis.
        m = all_p.shape[1]
        dest = (_stable_desc_rank(all_p).astype(np.intp) * m + np.arange(m)).ravel()
        sorted_p = np.empty(all_p.size, dtype=all_p.dtype)
        sorted_p[dest] = all_p.ravel()
        sorted_ids = np.empty(all_ids.size, dtype=all_ids.dtype)
        sorted_ids[dest] = all_ids.ravel()
        kept_p, kept_ids = sorted_p[:k * m].reshape(k, m), sorted_ids[:k * m].reshape(k, m)
    kept_sum = _col_sum(kept_p)
    rest_final = rest_new + (_col_sum(all_p) - kept_sum)

    # Normalise (the constant Z), flooring every label so no surfel is locked for ever.
    kept_valid = kept_ids != EMPTY_ID
    n_rest_new = (NUM_LABELS - kept_valid.sum(axis=0)).astype(f32)
    z = kept_sum + rest_final
    kept_p = np.where(kept_valid, np.maximum(kept_p / z, floor), f32(0.0))
    rest_final = np.maximum(rest_final / z, floor * n_rest_new)
    kept_p = kept_p / (_col_sum(kept_p) + rest_final)

    # Cache the most probable label (first maximal slot): the best explicit entry if it beats the
    # uniform share.
    best_p, best_id = kept_p[0], kept_ids[0]
    for j in range(1, k):
        better = kept_p[j] > best_p
        best_p = np.where(better, kept_p[j], best_p)
        best_id = np.where(better, kept_ids[j], best_id)
    u_new = rest_final / (_col_sum(kept_p) + rest_final) / np.maximum(n_rest_new, f32(1.0))
    top = np.where(best_p > u_new, best_id, EMPTY_ID)
    top_p = np.where(top != EMPTY_ID, best_p, f32(0.0))

    # ids / probs stay (k, M) slot rows (``_put_slots`` packs them); float16 through torch.
    out = {"ids": kept_ids.astype(np.uint8), "probs": _to_f16(kept_p), "lam": _to_f16(lam)[:, None],
           "top": top[:, None].astype(np.uint8), "top_p": _to_f16(top_p)[:, None]}
    if instance_ids is not None:
        inst = gather(inst_all).reshape(-1)
        tid = _as_np(instance_ids).reshape(-1).astype(inst.dtype)
        inst = np.where((c < BACKGROUND) & (top == c), tid, inst)
        out["instance"] = np.where(top == BACKGROUND, 0, inst)[:, None]
    for name, value in out.items():
        target = getattr(state, name)
        slots = name in ("ids", "probs")  # (k, M) slot rows, the others (M, 1)
        if on_host:
            if slots:
                _put_slots(_host(target), rows_np, value)
            else:
                _put_rows(_host(target), rows_np, value)
        else:
            target[rows_dev] = torch.from_numpy(np.ascontiguousarray(value.T) if slots else value).to(target.device, target.dtype)


def _as_np(x) -> np.ndarray:
    """numpy array of a tensor (copied to the host if needed) or array-like."""
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
