"""Loop closure benchmark (issue 11, section 2-3 targets).

Synthetic loop (``--scene synthetic``): a closed camera loop of the synthetic generator
(objectfusion.synthetic, Kinect-like noise), with drift injected into odometry: every tracked pose
is multiplied by a constant small motion (``--drift-deg`` yaw, ``--drift-mm`` sideways per frame),
as a biased tracker would report it. Run with and without loop closure; reports ATE, the accepted
closures and their cost, and the "double surface" measure: the surfels within 5 cm of the scene's
back wall and how many of those lie more than 1 cm off the wall plane (a second, drifted copy of
the wall lies off it).

TUM sample (``--scene tum``): the real sequence without injected drift, with and without loop
closure; ATE, accepted closures, and false closures (a closure that moved the frame's pose away
from the ground truth by more than 1 cm, measured after the ATE alignment of the final
trajectory).

    PYTHONPATH=$PWD .venv/bin/python bench/bench_loop_closure.py --scene synthetic [--frames 200]
        [--active-window 40] [--drift-deg 0.15] [--drift-mm 1.0] [--threads 2] [--no-merge]
    PYTHONPATH=$PWD .venv/bin/python bench/bench_loop_closure.py --scene tum [--data ../shared/data/tum_fr1_xyz_250]

With the merge of the two copies after a closure (surfels.surfel_merge; issue 11, session 8;
2-core shared CPU, load ~15-20, torch threads 1); "second layer": stable surfels with another
stable surfel facing the same way 1-5 cm along their normal and within their disc
(second_layer_fraction), over the whole map in its own frame:

- ``--scene synthetic --frames 160 --width 160 --height 120 --noise 0 --active-window 25
  --drift-deg 0.03 --drift-mm 0.3``: ATE 10.33 mm without, 4.33 mm with loop closure (58 % lower),
  one local closure at frame 136, 0 false closures. Second layer: 12.3 % without closure, 18.5 %
  with closure and ``--no-merge``, 13.3 % with the merge (2427 surfels merged; stable surfels
  13265 -> 11074). The back wall's slab: 123 surfels, 88.6 % more than 1 cm off the true plane
  without, 143 and 85.3 % with closure, merge or not; against the plane fitted to the slab's own
  surfels 0.8 % without and 2.8 % with closure: the back wall is one layer in every run, shifted by
  drift, and its old surfels are out of the closing view, so the merge leaves it as it is.
- ``--scene tum --active-window 40``: ATE 12.48 mm without, 12.40 mm with, 0 closures, 4 aligned
  views reactivated and merged (36045 surfels), 0 false closures.
- the presets (``--preset P --frames 300 --width 320 --height 240 --noise 1 --active-window 200
  --drift-deg 0 --drift-mm 0``): single 5.79, multi 1.82, occlusion 1.30, moving 1.84 mm both ways;
  no closure and no reactivation, so the same map.

Measured after the epoch restriction (the oldest piece of the inactive view only), the graph
ordered by last-fused time and the history correction spread in time (issue 11, session 7;
2-core shared CPU, load ~15, torch threads 1):

- ``--scene synthetic --frames 160 --width 160 --height 120 --noise 0 --active-window 25
  --drift-deg 0.03 --drift-mm 0.3``: ATE 10.33 mm without, **4.69 mm with** loop closure (55 %
  lower): one local closure at frame 136 (18.6 mm correction, the pose 31.0 -> 12.1 mm from the
  truth), 0 false closures. The back wall's 5 cm slab: 124 surfels, 88.7 % more than 1 cm off the
  plane (rms 22.6 mm) without; 142, 85.2 % (rms 19.6 mm) with: the old drifted pieces stay where
  they went inactive, so the double surface is not removed. Local closure 813 ms on 3 % of
  frames, global check 951 ms on 1 %.
- ``--scene tum --active-window 40``: ATE 12.45 mm without, 12.31 mm with loop closure, no
  correction applied (5 views found aligned and reactivated), 0 false closures; local closure
  223 ms on 30 % of frames, global check 304 ms on 12 %.

Earlier, with the model-to-model local closure and its residual test (2-core shared CPU, load
average ~20-25, torch threads 1; TUM frames undistorted by the reader; taken while
``slam.tracking.icp_sigma_noise_floor`` was on, which is now off by default and changed the TUM
sample's ATE by less than 0.01 mm):

- ``--scene tum --active-window 40``: ATE 12.46 mm without, 12.39 mm with loop closure; no
  correction applied (4 views found aligned and reactivated), 0 false closures; local closure
  187 ms on 30 % of frames, global check 336 ms on 12 %.
- ``--scene synthetic --frames 160 --width 160 --height 120 --noise 0 --active-window 25
  --drift-deg 0.03 --drift-mm 0.3``: ATE 10.26 mm both ways, **the 40 % target is not met**: the 12
  local registrations at the loop's end (frames 136-158) stop at 1.2-1.35 cm RMSE with
  corrections of 2-14 mm and are rejected ("little of the inactive view explained"); global
  candidates fail as before.

Before (live frame against the inactive model; TUM as recorded, not undistorted):

- ``--scene synthetic --frames 160 --width 160 --height 120 --noise 0 --active-window 25
  --drift-deg 0.03 --drift-mm 0.3``: ATE 10.39 mm without and with loop closure (no closure
  accepted; rejections: "little of the inactive view explained", "high icp residual", PnP
  "implausible jump"); the back wall's 5 cm slab holds 122 surfels, 89 % more than 1 cm off the
  plane, in both runs. Local closure 105 ms on 10 % of frames, global check 374 ms on 4 %; mean
  frame 98 vs 76 ms. With the closure residual floors raised to 1.5 cm / 0.05, one global closure
  is accepted and the ATE rises to 25.3 mm.
- ``--scene tum --active-window 40``: ATE 14.50 mm without, 15.93 mm with loop closure (3 local
  closures at frames 182, 214, 220, each moving the frame 2.5-9.4 mm away from the ground truth:
  under the 1 cm "false" mark, but harmful); local closure 177 ms on 30 % of frames, global check
  318 ms on 12 %. With the default active window (200) nothing goes inactive in 250 frames: 14.17
  mm both ways, no closure.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np


def drift_motion(deg: float, mm: float) -> np.ndarray:
    """A per-frame camera-frame motion: ``deg`` about the camera's y axis, ``mm`` along its x axis."""
    a = np.radians(deg)
    D = np.eye(4)
    D[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    D[0, 3] = mm * 1e-3
    return D


def apply_drift(slam, D: np.ndarray) -> None:
    """One frame of odometry drift: the last pose, the motion model's poses and the *active*
    surfels move together by ``D`` about the current camera (world motion ``T D T^-1``), as the
    map of a drifting tracker moves with its poses; the inactive map stays where it was mapped.
    Tracking stays self-consistent (the active model drifted with the camera), so the error
    grows exactly as injected until a closure finds the old surfaces."""
    import torch

    T = slam._poses[-1]
    W = T @ D @ np.linalg.inv(T)
    act = slam.active_mask()
    R = torch.as_tensor(W[:3, :3], dtype=torch.float32)
    t = torch.as_tensor(W[:3, 3], dtype=torch.float32)
    pos, nrm = slam.map.position, slam.map.normal
    pos[act] = pos[act] @ R.T + t
    nrm[act] = nrm[act] @ R.T
    slam._poses[-1] = W @ slam._poses[-1]
    # the motion model's last two poses: both move, so its velocity is unchanged
    slam._good_poses[-2:] = [W @ p for p in slam._good_poses[-2:]]


def run(frames, K, config, drift: np.ndarray | None, drift_frames: tuple[int, int], gt_t, gt_T):
    from surfels.evaluation import ate_rmse
    from surfels.slam import SurfelSLAM

    slam = SurfelSLAM(config, K)
    cost: dict[str, list[float]] = {}
    t0 = time.perf_counter()
    for i, f in enumerate(frames):
        r = slam.step(f)
        if drift is not None and drift_frames[0] <= i < drift_frames[1] and r.tracking_ok:
            apply_drift(slam, drift)
        for k in ("ms_local_closure", "ms_global_check", "ms_total"):
            if k in r.stats:
                cost.setdefault(k, []).append(r.stats[k])
    elapsed = time.perf_counter() - t0
    ts, poses = slam.trajectory()
    ok = slam.tracking_ok
    ate = ate_rmse(ts[ok], poses[ok], gt_t, gt_T)
    return slam, ate, cost, elapsed


def wall_slab(slam, seq) -> dict:
    """Surfels within 5 cm of the room's back wall plane (the wall the loop faces), and those
    more than 1 cm off it: a double surface shows as many surfels off the plane. World frame of
    the first camera (the SLAM's), mapped through the first ground-truth pose."""
    T0 = seq.poses[0]
    p = slam.map.position.double().numpy() @ T0[:3, :3].T + T0[:3, 3]  # SLAM world -> scene world
    room = seq.config.room
    # The loop starts at azimuth ~-90 deg around the cluster: the camera looks along +y, at the
    # wall y = +depth/2.
    y_wall = room.depth / 2.0
    d = np.abs(p[:, 1] - y_wall)
    slab = d < 0.05
    out = {"slab_surfels": int(slab.sum()), "off_plane_1cm": int((slab & (d > 0.01)).sum()),
           "off_plane_fraction": float((slab & (d > 0.01)).sum() / max(slab.sum(), 1)),
           "rms_distance_mm": float(np.sqrt(np.mean(d[slab] ** 2)) * 1e3) if slab.any() else float("nan")}
    # The same slab against the plane fitted to its own surfels (least squares, SVD): a map that
    # is one layer but shifted or tilted by the remaining drift lies on that plane; a double
    # surface (two layers) does not, whatever the truth.
    q = p[slab]
    if len(q) >= 3:
        c = q.mean(0)
        n = np.linalg.svd(q - c, full_matrices=False)[2][-1]
        e = np.abs((q - c) @ n)
        out.update(off_fitted_plane_fraction=float((e > 0.01).mean()), fitted_rms_mm=float(np.sqrt(np.mean(e**2)) * 1e3))
    return out


def second_layer_fraction(slam, lo_m: float = 0.01, hi_m: float = 0.05) -> dict:
    """Over the whole map's stable surfels: the fraction that have a second layer behind or in
    front, i.e. a stable surfel facing the same way (normals within 30 degrees) whose centre lies
    within the larger disc radius across the normal and between ``lo_m`` and ``hi_m`` along it. A
    single surface has its neighbours in its own plane; two copies of one surface a centimetre
    or more apart show here, whatever the ground truth (the map's own frame)."""
    from scipy.spatial import cKDTree

    m = slam.map
    st = m.confidence >= slam.config.map.confidence_threshold
    p, n, r = (x[st].double().numpy() for x in (m.position, m.normal, m.radius))
    if len(p) < 2:
        return {"stable_surfels": int(len(p)), "second_layer_fraction": float("nan")}
    pairs = cKDTree(p).query_pairs(float(np.hypot(r.max(), hi_m)), output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    d = p[j] - p[i]
    along = np.abs(np.einsum("ij,ij->i", d, n[i]))
    across = np.linalg.norm(d - np.einsum("ij,ij->i", d, n[i])[:, None] * n[i], axis=1)
    layer = (along >= lo_m) & (along <= hi_m) & (across <= np.maximum(r[i], r[j])) & (np.einsum("ij,ij->i", n[i], n[j]) > np.cos(np.radians(30)))
    has = np.zeros(len(p), bool)
    has[i[layer]] = True
    has[j[layer]] = True
    return {"stable_surfels": int(len(p)), "second_layer_fraction": float(has.mean())}


def closure_errors(slam, stamp_of_index: dict, first_stamp: float, gt_t, gt_T) -> list[dict]:
    """Per accepted closure, the frame's position error against the ground truth before and
    after the closure, both relative to the first frame (the SLAM's world is the first camera's,
    and the old surfaces a closure pins down hold that frame). A closure that moves the pose
    more than 1 cm farther from the truth is false."""
    def gt_at(stamp: float) -> np.ndarray:
        return gt_T[int(np.argmin(np.abs(gt_t - stamp)))]

    G0inv = np.linalg.inv(gt_at(first_stamp))
    out = []
    for c in slam.events.loop_closures:
        g = (G0inv @ gt_at(stamp_of_index[c["frame"]]))[:3, 3]
        eb = float(np.linalg.norm(np.asarray(c["pose_before"])[:3, 3] - g))
        ea = float(np.linalg.norm(np.asarray(c["pose_after"])[:3, 3] - g))
        out.append({"frame": c["frame"], "error_before_mm": eb * 1e3, "error_after_mm": ea * 1e3, "false": ea > eb + 0.01})
    return out


def summarise(label, slam, ate, cost, elapsed, n) -> dict:
    ev = slam.events
    return {
        "run": label, "ate_rmse_m": ate["ate_rmse_m"], "estimated": int(slam.tracking_ok.sum()), "frames": n,
        "closures": [{k: c[k] for k in ("frame", "kind", "keyframe", "correction_m", "correction_deg", "constraint_error_m", "ms")}
                     for c in ev.loop_closures],
        "rejected_closures": dict(ev.rejected_closures), "reactivations": ev.closure_reactivations,
        "failures": len(ev.failures),
        "merged_surfels": slam._closer.stats["merged_surfels"] if slam._closer is not None else 0,
        "cost": {k: {"ms_mean": float(np.mean(v)), "fraction_of_frames": len(v) / n} for k, v in cost.items()},
        "seconds": elapsed,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", choices=("synthetic", "tum"), default="synthetic")
    ap.add_argument("--preset", default="multi")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--active-window", type=int, default=40)
    ap.add_argument("--drift-deg", type=float, default=0.15)
    ap.add_argument("--drift-mm", type=float, default=1.0)
    ap.add_argument("--drift-from", type=int, default=20)
    ap.add_argument("--drift-to", type=int, default=100)
    ap.add_argument("--noise", type=int, default=1)
    ap.add_argument("--data", default="../shared/data/tum_fr1_xyz_250")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", default=None)
    ap.add_argument("--save-maps", default=None, help="write each run's surfels (scene world frame) to PREFIX_<run>.npz")
    ap.add_argument("--no-merge", action="store_true", help="keep both copies after a closure (loop_closure.merge.enabled false)")
    args = ap.parse_args()

    import torch

    from surfels.config import SLAMConfig

    torch.set_num_threads(args.threads)
    rows = []
    if args.scene == "synthetic":
        from objectfusion.synthetic import SyntheticSequence

        seq = SyntheticSequence(preset=args.preset, frames=args.frames, seed=args.seed, noise=bool(args.noise), width=args.width,
                                height=args.height)
        frames = list(seq)
        K = seq.intrinsics
        drift = drift_motion(args.drift_deg, args.drift_mm)
        head = (f"synthetic {args.preset} seed {args.seed}, {args.frames} frames {args.width}x{args.height}, "
                f"noise {'on' if args.noise else 'off'}, drift {args.drift_deg} deg + {args.drift_mm} mm per frame over frames "
                f"{args.drift_from}-{args.drift_to - 1}, active window {args.active_window}")
    else:
        from objectfusion.datasets import open_dataset

        ds = open_dataset(args.data)
        frames = list(ds)
        K = ds.intrinsics
        drift = None
        from pathlib import Path

        from surfels.trajectory import read_tum_trajectory

        tum_gt = read_tum_trajectory(Path(args.data) / "groundtruth.txt")
        head = f"TUM sample {args.data}, {len(frames)} frames, no injected drift, active window {args.active_window}"
    if args.scene == "synthetic":
        gt_t = np.array([f.timestamp for f in frames])
        gt_T = np.stack([f.gt_pose for f in frames])
    else:
        gt_t, gt_T = tum_gt
    frames = [replace(f, gt_pose=None) for f in frames]
    for label, enabled in (("without loop closure", False), ("with loop closure", True)):
        cfg = SLAMConfig()
        cfg.map.active_window = args.active_window
        cfg.loop_closure.enabled = enabled
        cfg.loop_closure.merge.enabled = not args.no_merge
        slam, ate, cost, elapsed = run(frames, K, cfg, drift, (args.drift_from, args.drift_to), gt_t, gt_T)
        row = summarise(label, slam, ate, cost, elapsed, len(frames))
        row["closure_errors"] = closure_errors(slam, {f.index: f.timestamp for f in frames}, frames[0].timestamp, gt_t, gt_T)
        row["false_closures"] = sum(e["false"] for e in row["closure_errors"])
        if args.scene == "synthetic":
            row["wall"] = wall_slab(slam, seq)
            row["layers"] = second_layer_fraction(slam)
        if args.save_maps:
            m = slam.map
            np.savez(f"{args.save_maps}_{'with' if enabled else 'without'}.npz", position=m.position.numpy(), normal=m.normal.numpy(),
                     radius=m.radius.numpy(), confidence=m.confidence.numpy(), t=m.t.numpy(), t0=m.t0.numpy(),
                     T0=seq.poses[0] if args.scene == "synthetic" else np.eye(4))
        rows.append(row)
    print(head + f"; torch threads {args.threads}; machine: 2-core shared CPU, loaded")
    for r in rows:
        print(f"{r['run']}: ATE {r['ate_rmse_m'] * 1e3:.2f} mm over {r['estimated']}/{r['frames']} frames, "
              f"{len(r['closures'])} closures {[(c['frame'], c['kind'], round(c['correction_m'] * 1e3, 1)) for c in r['closures']]}, "
              f"rejected {r['rejected_closures']}, reactivations {r['reactivations']}, merged surfels {r['merged_surfels']}, "
              f"failures {r['failures']}, {r['seconds']:.1f} s")
        print(f"   false closures: {r['false_closures']}; errors before -> after (mm): "
              f"{[(e['frame'], round(e['error_before_mm'], 1), round(e['error_after_mm'], 1)) for e in r['closure_errors']]}")
        if "wall" in r:
            print(f"   back wall: {r['wall']}")
            print(f"   second layer (1-5 cm, map frame): {r['layers']}")
        print("   cost: " + ", ".join(f"{k[3:]} {v['ms_mean']:.1f} ms on {v['fraction_of_frames']:.0%} of frames" for k, v in r["cost"].items()))
    a0, a1 = rows[0]["ate_rmse_m"], rows[1]["ate_rmse_m"]
    print(f"ATE with / without loop closure: {a1 / a0:.2f} ({(1 - a1 / a0) * 100:.0f} % lower)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
