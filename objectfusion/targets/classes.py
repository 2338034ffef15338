"""Class evidence of a target: which detector classes may be one object, and the fused class
distribution of each target.

Real detectors call one object by several names from frame to frame (a monitor is ``tv`` in one
frame and ``laptop`` in the next; a mug ``cup`` or ``vase``). Associating detections with targets
by exact label (the paper's MIX) then splits one object into several targets. Here:

* ``ClassGroups`` says which labels may be associated with each other: every label of one
  confusion set is compatible with the others; a label in no set is compatible with itself only
  (mode ``"confusion_sets"``); ``"exact"`` is the paper's rule; ``"any"`` associates by geometry
  alone.
* A target keeps a class distribution over the COCO-80 classes, updated with each detection that
  confirms it (``update_class_evidence``): either a score-weighted histogram (each detection adds
  its score to its class; the distribution is the normalised histogram) or the recursive Bayesian
  update of SemanticFusion (McCormac et al., ICRA 2017: p(c) <- p(c) L(c) / Z, with the
  detection's likelihood L = score for its class and the remaining mass spread evenly over the
  other classes). The target's class is the distribution's mode.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

#: number of classes of the project vocabulary (COCO-80)
N_CLASSES = 80


class ClassGroups:
    """Which class names may be associated with each other.

    mode: "exact" (same label only), "confusion_sets" (same label, or both in one of ``sets``),
    "any" (all labels compatible). sets: lists of class names; a name in several sets joins them
    into one group.
    """

    MODES = ("exact", "confusion_sets", "any")

    def __init__(self, mode: str = "confusion_sets", sets: Iterable[Sequence[str]] = ()) -> None:
        if mode not in self.MODES:
            raise ValueError(f"targets.association: expected one of {self.MODES}, got {mode!r}")
        self.mode = mode
        self._group: dict[str, str] = {}
        if mode == "confusion_sets":
            for s in sets:
                names = [str(n) for n in s]
                if not names:
                    continue
                # union: a name already grouped pulls the whole set into its group
                roots = {self._group.get(n, n) for n in names}
                root = min(roots)
                for n, g in list(self._group.items()):
                    if g in roots:
                        self._group[n] = root
                for n in names:
                    self._group[n] = root

    def group(self, label: str) -> str:
        """The group a label belongs to (its own name when in no set; "" for every label in "any")."""
        if self.mode == "any":
            return ""
        if self.mode == "exact":
            return label
        return self._group.get(label, label)

    def compatible(self, a: str, b: str) -> bool:
        return self.group(a) == self.group(b)

    def matrix(self, labels_a: Sequence[str], labels_b: Sequence[str]) -> np.ndarray:
        """(N, M) bool: label A[i] may be associated with label B[j]."""
        ga = [self.group(x) for x in labels_a]
        gb = [self.group(x) for x in labels_b]
        if not ga or not gb:
            return np.zeros((len(ga), len(gb)), dtype=bool)
        codes: dict[str, int] = {}
        ca = np.array([codes.setdefault(x, len(codes)) for x in ga])
        cb = np.array([codes.setdefault(x, len(codes)) for x in gb])
        return ca[:, None] == cb[None, :]


def new_class_evidence(rule: str) -> np.ndarray:
    """Evidence of a target before any detection: zeros (histogram) or the uniform prior (bayes)."""
    if rule == "histogram":
        return np.zeros(N_CLASSES)
    if rule == "bayes":
        return np.full(N_CLASSES, 1.0 / N_CLASSES)
    raise ValueError(f"targets.class_fusion: expected 'histogram' or 'bayes', got {rule!r}")


def update_class_evidence(evidence: np.ndarray, class_id: int, score: float, rule: str,
                          score_floor: float = 0.05, score_cap: float = 0.95) -> np.ndarray:
    """The evidence after one detection of ``class_id`` with ``score`` (in [0, 1]).

    histogram: evidence[class_id] += score. bayes: evidence * L normalised, L[class_id] = s,
    L[other] = (1 - s) / (N_CLASSES - 1), with s = score clipped to [score_floor, score_cap] (a
    score of 1 would make every later detection powerless). Returns a new array."""
    if not 0 <= class_id < N_CLASSES:
        return evidence.copy()
    out = evidence.astype(np.float64, copy=True)
    if rule == "histogram":
        out[class_id] += float(score)
        return out
    if rule == "bayes":
        s = min(max(float(score), score_floor), score_cap)
        like = np.full(N_CLASSES, (1.0 - s) / (N_CLASSES - 1))
        like[class_id] = s
        out *= like
        total = out.sum()
        return out / total if total > 0 else new_class_evidence("bayes")
    raise ValueError(f"targets.class_fusion: expected 'histogram' or 'bayes', got {rule!r}")


def merge_class_evidence(a: np.ndarray, b: np.ndarray, rule: str) -> np.ndarray:
    """Evidence of one target made of two: sum of histograms; product of the two posteriors over
    the shared prior (bayes: both saw independent detections of one object)."""
    if rule == "histogram":
        return a + b
    prior = new_class_evidence("bayes")
    out = a * b / prior
    total = out.sum()
    return out / total if total > 0 else prior


def class_distribution(evidence: np.ndarray) -> np.ndarray:
    """(N_CLASSES,) probabilities summing to 1 (uniform when there is no evidence)."""
    total = float(evidence.sum())
    if total <= 0:
        return np.full(N_CLASSES, 1.0 / N_CLASSES)
    return evidence / total


def class_mode(evidence: np.ndarray, fallback: int = -1) -> int:
    """The most probable class (ties: the lower id); ``fallback`` when there is no evidence."""
    if not (evidence > 0).any() or np.ptp(evidence) == 0:
        return fallback
    return int(np.argmax(evidence))
