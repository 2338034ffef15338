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

Everything is vectorised over the updated surfels (torch index ops); rows passed to one call
must be unique.
"""

from __future__ import annotations

from dataclasses import dataclass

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
    """
    if rows.numel() == 0:
        return
    rows = rows.long()
    c = labels.long()
    if bool(((c < 0) | (c >= NUM_LABELS)).any()):
        raise ValueError(f"fuse_observations: labels must lie in 0..{NUM_LABELS - 1}")
    a = strengths.float().clamp(1e-6, 1.0 - 1e-6)
    b = (1.0 - a) / (NUM_LABELS - 1)
    floor = cfg.probability_floor

    ids = state.ids[rows].long()  # (M, k); empty slots hold id 255 and probability 0
    valid = ids != EMPTY_ID
    p = state.probs[rows].float()
    n_rest = (NUM_LABELS - valid.sum(dim=1)).float()
    rest = torch.maximum(1.0 - p.sum(dim=1), floor * n_rest)
    u = rest / n_rest.clamp(min=1.0)

    # The surfel's label before this frame (-1: none), for eq. 18 (cached by the last update).
    old_label = state.top.view(-1)[rows].long()
    old_label = torch.where(old_label == EMPTY_ID, torch.full_like(old_label, -1), old_label)

    # eq. 16: prior x likelihood (explicit entries, the new entry for c, and the uniform rest).
    match = ids == c[:, None]
    has_c = match.any(dim=1)
    p_new = p * torch.where(match, a[:, None], b[:, None])
    u_c = torch.where(has_c, torch.zeros_like(u), u)  # prior of c when it is not explicit yet
    cand = u_c * a
    rest_new = (rest - u_c).clamp(min=0.0) * b

    # eq. 18: lambda grows on a label match, shrinks on a mismatch, unchanged without history.
    lam = state.lam.view(-1)[rows].float()
    factor = torch.where(old_label == c, 1.0 + cfg.theta_lambda, 1.0 - cfg.theta_lambda)
    lam = torch.where(old_label >= 0, lam * factor, lam).clamp(cfg.lambda_min, cfg.lambda_max)

    # eq. 17: scale the target label's probability by lambda (normalised below).
    if cfg.lambda_target == "new":
        p_new = torch.where(match, p_new * lam[:, None], p_new)
        cand = cand * lam
    elif cfg.lambda_target == "old":
        p_new = torch.where(ids == old_label[:, None], p_new * lam[:, None], p_new)
    else:
        raise ValueError(f"LabellingConfig.lambda_target: expected 'new' or 'old', got {cfg.lambda_target!r}")

    # Keep the k most probable explicit entries; the dropped one joins the uniform rest.
    k = state.top_k
    all_p = torch.cat([p_new, cand[:, None]], dim=1)
    all_ids = torch.cat([ids, torch.where(has_c, torch.full_like(c, EMPTY_ID), c)[:, None]], dim=1)
    kept_p, slot = all_p.topk(k, dim=1)
    kept_ids = all_ids.gather(1, slot)
    rest_final = rest_new + (all_p.sum(dim=1) - kept_p.sum(dim=1))

    # Normalise (the constant Z), flooring every label so no surfel is locked for ever.
    kept_valid = kept_ids != EMPTY_ID
    n_rest_new = (NUM_LABELS - kept_valid.sum(dim=1)).float()
    z = kept_p.sum(dim=1) + rest_final
    kept_p = torch.where(kept_valid, (kept_p / z[:, None]).clamp(min=floor), torch.zeros_like(kept_p))
    rest_final = torch.maximum(rest_final / z, floor * n_rest_new)
    kept_p = kept_p / (kept_p.sum(dim=1) + rest_final)[:, None]

    # Cache the most probable label: the best explicit entry if it beats the uniform share.
    best_p, best_slot = kept_p.max(dim=1)
    u_new = rest_final / (kept_p.sum(dim=1) + rest_final) / n_rest_new.clamp(min=1.0)
    top = torch.where(best_p > u_new, kept_ids.gather(1, best_slot[:, None])[:, 0], torch.full_like(c, EMPTY_ID))

    state.ids[rows] = kept_ids.to(torch.uint8)
    state.probs[rows] = kept_p.to(state.probs.dtype)
    state.lam.view(-1)[rows] = lam.to(state.lam.dtype)
    state.top.view(-1)[rows] = top.to(torch.uint8)
    state.top_p.view(-1)[rows] = torch.where(top != EMPTY_ID, best_p, torch.zeros_like(best_p)).to(state.top_p.dtype)

    if instance_ids is not None:
        inst = state.instance.view(-1)[rows]
        tid = instance_ids.to(inst.dtype)
        inst = torch.where((c < BACKGROUND) & (top == c), tid, inst)
        inst = torch.where(top == BACKGROUND, torch.zeros_like(inst), inst)
        state.instance.view(-1)[rows] = inst
