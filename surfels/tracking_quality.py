"""Per-frame trust decision on a tracked pose, and the lost / relocalised bookkeeping of a run.

The frame-to-model tracker (:mod:`surfels.tracking`) already refuses a pose when it has almost no
data (too few inliers, a singular system, a huge jump). Those tests are loose on purpose: they are
the tracker's last line of defence. A pose can pass all of them and still be wrong, e.g. when a
person fills half of the view and ICP slides along them, or when the camera teleports and ICP
settles in a local minimum on a similar-looking wall. :func:`assess_tracking` reads the tracker's
own evidence at the converged pose and decides whether the frame may be fused:

- the fraction of the live depth that the model explains (ICP inliers / valid live pixels): an
  obstacle or a view of unmapped space explains little;
- the inlier fraction among the associated pairs (inliers / live points that landed on a rendered
  surfel): a misaligned pose lands on surfels that do not agree with the live surface;
- the final point-to-plane RMSE over the inliers and the photometric RMSE (a wrong pose that
  happens to fit the geometry, e.g. along a plane, does not fit the texture);
- the conditioning of the 6x6 system (its smallest Jacobi-scaled eigenvalue);
- the jump of the estimate against the constant-velocity prediction (the tracker's initial guess).

:class:`TrackingMonitor` turns the per-frame decisions into a run's record
(:class:`TrackingEvents`): failed frames, lost intervals (``lost_after`` consecutive failures) and
relocalisations, all with frame numbers, for a run summary.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np


@dataclass
class TrackingQualityConfig:
    """Thresholds of the per-frame trust decision (each one alone fails a frame).

    Most tests are relative to the sequence's own recent history (the median over the last
    ``reference_window`` trusted frames): how much of the depth a correct pose explains, or how
    large its residuals are, depends on the sensor noise, the scene and the texture (the TUM
    sample explains 0.27-0.72 of its depth, a noisy synthetic room with far walls ~0.4, a
    noise-free room ~0.75), while a failure shows as a sudden change. The absolute bounds are
    wide floors.
    """

    # Check the tracker's evidence at all (False = trust every pose the tracker itself accepts).
    enabled: bool = True
    # Trusted frames whose statistics form the reference (median) of the relative tests.
    reference_window: int = 30
    # The relative tests start once this many trusted frames form the reference (one or two
    # frames of a fresh map are no reference: their residuals are still settling).
    min_reference_frames: int = 5
    # Fail when the fraction of the valid live depth explained by the model (ICP inliers / live
    # depth pixels) falls below this multiple of the reference: exploring new space lowers it by a
    # few percent per frame at hand-held speeds, an obstacle filling the view or a wrong pose
    # (teleport test: 0.25 against 0.75) halves it at once.
    min_relative_explained: float = 0.5
    # Absolute floor of the explained fraction (whatever the history).
    min_explained_fraction: float = 0.15
    # Fail when the inlier fraction among the associated pairs (live points that project onto a
    # rendered surfel and pass the distance / normal gates) falls below this multiple of the
    # reference: a wrong pose lands on surfels of other surfaces.
    min_relative_inlier_fraction: float = 0.6
    # Absolute floor of the inlier fraction among associations.
    min_inlier_fraction: float = 0.2
    # Fail when the point-to-plane RMSE over the inliers exceeds this multiple of the reference.
    max_relative_icp_rmse: float = 3.0
    # The relative ICP test never fails an RMSE below this (metres): noise-free data has
    # sub-millimetre residuals whose ratios mean nothing.
    icp_rmse_floor_m: float = 0.005
    # Absolute bound on the point-to-plane RMSE, metres: inliers are gated at
    # tracking.dist_threshold_m (10 cm), a wrong pose's residuals spread over that gate; the
    # Kinect's noise at 3-4 m is 2-3 cm (sigma_z = 0.0012 + 0.0019 (z - 0.4)^2, Nguyen et al.).
    max_icp_rmse_m: float = 0.03
    # Fail when the photometric RMSE over the inliers exceeds this multiple of the reference
    # (teleport test: 0.16 against 0.045; an aligned view differs by exposure and noise only).
    max_relative_rgb_rmse: float = 2.5
    # The relative photometric test never fails an RMSE below this (intensity in [0, 1]; 0.05 is
    # about 13 grey levels, within exposure changes of an aligned view).
    rgb_rmse_floor: float = 0.05
    # Minimum smallest eigenvalue of the Jacobi-scaled (unit diagonal) 6x6 system; the six
    # eigenvalues sum to 6, so this is unit-free: 0 means one motion direction is not
    # constrained at all (a single plane with ICP alone). Correct poses: >= 0.08 on the TUM
    # sample, >= 0.03 on the noisy synthetic 'multi' room; the teleport test's wrong pose: 7e-4.
    min_eigenvalue: float = 1.0e-3
    # Maximum translation / rotation of the estimate away from the constant-velocity prediction
    # (metres, degrees). A hand-held camera at 30 Hz changes its velocity by a few cm and
    # degrees per frame at most (TUM sample: <= 2.6 cm, <= 1.1 deg); the tracker's converge
    # basin is about the 10 cm association gate, so a larger correction is a guess.
    max_translation_jump_m: float = 0.15
    max_rotation_jump_deg: float = 15.0
    # This many consecutive failed frames make the system lost: it stops fusing and tracking from
    # the last good pose and relocalises every frame instead. One or two failures (a blur, a
    # dropped depth frame) are bridged by tracking from the last good pose.
    lost_after: int = 3

    def __post_init__(self) -> None:
        if self.lost_after < 1:
            raise ValueError(f"TrackingQualityConfig.lost_after must be >= 1, got {self.lost_after}")
        if self.reference_window < 1:
            raise ValueError(f"TrackingQualityConfig.reference_window must be >= 1, got {self.reference_window}")
        for name in ("min_explained_fraction", "min_inlier_fraction"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"TrackingQualityConfig.{name} must be in [0, 1], got {v}")


# The statistics the relative tests compare with their recent median.
REFERENCE_KEYS = ("explained", "inlier_fraction", "icp_rmse_m", "rgb_rmse")


def evidence(stats: dict) -> dict:
    """The trust evidence of a tracker's ``TrackingResult.stats`` (NaN where missing)."""

    def val(key: str) -> float:
        v = stats.get(key)
        return float("nan") if v is None else float(v)

    assoc = val("associated")
    return {
        "explained": val("inlier_ratio"),
        "inlier_fraction": val("inliers") / assoc if assoc > 0 else float("nan"),
        "icp_rmse_m": val("icp_rmse_m"),
        "rgb_rmse": val("rgb_rmse"),
        "min_eigenvalue": val("min_eigenvalue"),
        "translation_jump_m": val("translation_jump_m"),
        "rotation_jump_deg": val("rotation_jump_deg"),
    }


def assess_tracking(stats: dict, config: TrackingQualityConfig, reference: dict | None = None) -> str:
    """The reason a tracked pose is not to be trusted, or "" when it is.

    stats: the tracker's ``TrackingResult.stats`` of a pose the tracker accepted (inliers,
    inlier_ratio, associated, icp_rmse_m, rgb_rmse, min_eigenvalue, translation_jump_m,
    rotation_jump_deg). reference: medians of :data:`REFERENCE_KEYS` over recent trusted frames
    (:meth:`TrackingMonitor.reference`); None or NaN entries skip the relative tests. A statistic
    that is missing or NaN (e.g. no RGB term) is not tested (NaN comparisons are False).
    """
    if not config.enabled:
        return ""
    e = evidence(stats)
    ref = reference or {}
    nan = float("nan")
    if ref.get("frames", 0) < config.min_reference_frames:
        ref = {}
    if e["explained"] < max(config.min_explained_fraction, config.min_relative_explained * ref.get("explained", nan) if "explained" in ref else 0.0):
        return "little depth explained"
    if e["inlier_fraction"] < max(config.min_inlier_fraction, config.min_relative_inlier_fraction * ref["inlier_fraction"] if "inlier_fraction" in ref else 0.0):
        return "few inliers among associations"
    inf = float("inf")
    icp_limit = max(config.icp_rmse_floor_m, config.max_relative_icp_rmse * ref["icp_rmse_m"]) if "icp_rmse_m" in ref else inf
    if e["icp_rmse_m"] > min(config.max_icp_rmse_m, icp_limit):
        return "high icp residual"
    rgb_limit = max(config.rgb_rmse_floor, config.max_relative_rgb_rmse * ref["rgb_rmse"]) if "rgb_rmse" in ref else inf
    if e["rgb_rmse"] > rgb_limit:
        return "high photometric residual"
    if e["min_eigenvalue"] < config.min_eigenvalue:
        return "ill-conditioned"
    if e["translation_jump_m"] > config.max_translation_jump_m or e["rotation_jump_deg"] > config.max_rotation_jump_deg:
        return "jump from motion model"
    return ""


@dataclass
class TrackingEvents:
    """A run's record of tracking trouble, frame numbers being the SLAM's step counter (0-based).

    failures: (frame, reason) of every frame that was not fused because its pose was not trusted
        (including the frames while lost).
    lost_intervals: [first, last] frames of each period the system was lost (``last`` is None
        while it still is).
    relocalisations: one dict per accepted relocalisation: frame, source ("keyframe" /
        "pnp" / "last pose"), keyframe (its frame number, -1 for the last pose), the verification
        statistics.
    rejected_candidates: how many relocalisation candidates failed verification.
    loop_closures: one dict per accepted loop closure (:mod:`surfels.loop_closure`): frame, kind
        ("local" / "global"), keyframe (-1 for local), correction_m / correction_deg (the pose
        correction), constraints, constraint_error_m, the registration's inliers and icp_rmse_m,
        ms, pose_before / pose_after (the frame's T_wc before and after the closure).
    rejected_closures: reason -> count of closure registrations that failed acceptance
        ("global: ..." for keyframe candidates).
    closure_reactivations: registrations that found the inactive model already aligned (its
        surfels in view were made active again, nothing deformed).
    """

    failures: list[tuple[int, str]] = field(default_factory=list)
    lost_intervals: list[list] = field(default_factory=list)
    relocalisations: list[dict] = field(default_factory=list)
    rejected_candidates: int = 0
    loop_closures: list[dict] = field(default_factory=list)
    rejected_closures: dict = field(default_factory=dict)
    closure_reactivations: int = 0

    def to_dict(self) -> dict:
        """JSON-ready: the record as a summary.json would hold it."""
        d = asdict(self)
        d["failures"] = [{"frame": int(f), "reason": r} for f, r in self.failures]
        d["relocalisations"] = [
            {k: (float(v) if isinstance(v, float) and math.isfinite(v) else v) for k, v in r.items()} for r in self.relocalisations
        ]
        return d


class TrackingMonitor:
    """Counts consecutive failures and says when the system is lost; records :class:`TrackingEvents`.

    Frame numbers are whatever the caller passes (SurfelSLAM passes ``RGBDFrame.index``).
    """

    def __init__(self, config: TrackingQualityConfig) -> None:
        self.config = config
        self.events = TrackingEvents()
        self.consecutive_failures = 0
        self.lost = False
        # Relocalised, and no frame tracked since (the caller relocalises again on a failure).
        self.recovering = False
        self._first_failure = -1
        self._last_failure = -1
        self._history: list[dict] = []  # evidence of recent trusted tracked frames

    def record_evidence(self, stats: dict) -> None:
        """Add a trusted frame's tracker statistics to the reference of the relative tests."""
        e = evidence(stats)
        self._history.append({k: e[k] for k in REFERENCE_KEYS})
        del self._history[: -self.config.reference_window]

    def reference(self) -> dict:
        """Median of each of :data:`REFERENCE_KEYS` over the recent trusted frames (keys with no
        finite value are left out), and ``frames``: how many frames it has."""
        out = {"frames": len(self._history)}
        for k in REFERENCE_KEYS:
            v = np.array([h[k] for h in self._history], dtype=np.float64)
            v = v[np.isfinite(v)]
            if v.size:
                out[k] = float(np.median(v))
        return out

    def failed(self, frame: int, reason: str) -> None:
        """Frame ``frame`` was not fused because of ``reason``."""
        self.events.failures.append((int(frame), reason))
        if self.consecutive_failures == 0:
            self._first_failure = int(frame)
        self._last_failure = int(frame)
        self.consecutive_failures += 1
        if not self.lost and self.consecutive_failures >= self.config.lost_after:
            self.lost = True
            # Lost since the first of the failures in a row: none of them was estimated.
            self.events.lost_intervals.append([self._first_failure, None])

    def succeeded(self, frame: int, relocalised: bool = False) -> None:
        """Frame ``frame`` was tracked (or, with ``relocalised``, relocalised) and fused."""
        self.consecutive_failures = 0
        if not relocalised:
            self.recovering = False
        if self.lost:
            self.lost = False
            self.events.lost_intervals[-1][1] = self._last_failure

    def relocalised(self, frame: int, record: dict) -> None:
        """Frame ``frame`` was relocalised: recovering until a frame is tracked again."""
        self.events.relocalisations.append({"frame": int(frame), **record})
        self.recovering = True

    # ------------------------------------------------------------------------------ checkpoints

    def state_dict(self) -> dict:
        """Everything the monitor carries between frames (plain values and one array): the events
        so far, the failure streak, the lost / recovering flags and the reference history."""
        e = self.events
        return {
            "failures": [[int(f), str(r)] for f, r in e.failures],
            "lost_intervals": [[int(a), None if b is None else int(b)] for a, b in e.lost_intervals],
            "relocalisations": [dict(r) for r in e.relocalisations],
            "rejected_candidates": int(e.rejected_candidates),
            "consecutive_failures": int(self.consecutive_failures),
            "lost": bool(self.lost),
            "recovering": bool(self.recovering),
            "first_failure": int(self._first_failure),
            "last_failure": int(self._last_failure),
            "history": np.array([[h[k] for k in REFERENCE_KEYS] for h in self._history], dtype=np.float64).reshape(-1, len(REFERENCE_KEYS)),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`; raises ValueError naming the field that does not fit."""
        hist = np.asarray(state["history"], dtype=np.float64)
        if hist.ndim != 2 or hist.shape[1] != len(REFERENCE_KEYS):
            raise ValueError(f"tracking monitor state: history is {hist.shape}, expected (n, {len(REFERENCE_KEYS)})")
        intervals = [[int(a), None if b is None else int(b)] for a, b in state["lost_intervals"]]
        if bool(state["lost"]) != bool(intervals and intervals[-1][1] is None):
            raise ValueError("tracking monitor state: the lost flag does not match the open lost interval")
        self.events = TrackingEvents(
            failures=[(int(f), str(r)) for f, r in state["failures"]],
            lost_intervals=intervals,
            relocalisations=[dict(r) for r in state["relocalisations"]],
            rejected_candidates=int(state["rejected_candidates"]),
        )
        self.consecutive_failures = int(state["consecutive_failures"])
        self.lost = bool(state["lost"])
        self.recovering = bool(state["recovering"])
        self._first_failure = int(state["first_failure"])
        self._last_failure = int(state["last_failure"])
        self._history = [dict(zip(REFERENCE_KEYS, (float(x) for x in row))) for row in hist[-self.config.reference_window:]]
