"""Benchmark (issue 12): dynamic scenes with and without the motion mask.

Per dataset, SurfelSLAM runs twice on the same frames: motion mask and stable free-space removal
on (today's defaults) and off. Printed per run: ATE RMSE (rigid alignment, TUM definition),
frames the tracker rejected, the mean cost of the motion mask per frame (``ms_dynamic_mask``), the
mean cost of the re-solve (frames that needed it), frames re-tracked, the mean and largest share
of the frame that was masked and the frames with a non-empty mask, and the mean of tracking alone
(``ms_track``) as the baseline of the same run.

Synthetic datasets also report the map against the ground-truth geometry: ``ghost`` surfels (more
than 5 cm from every static surface and from the moved chair at its final place: the person's
smear) and ``old_chair`` surfels (inside the chair's box at its first place, more than 5 cm from
the chair at its final place and from everything static).

    .venv/bin/python bench/bench_dynamic.py [--data walking,multi,tum] [--frames 300] [--seed 0] [--modes off,on] [--set KEY=VALUE]

``multi`` with the same seed is the person-free run of ``walking``'s camera path.

The segmentation figures come from the whole pipeline (``objectfusion run`` with the simulated
detector, then ``objectfusion eval run``); ``--static-iou RUN GT`` adds the mean IoU of the static
objects over the pixels the ground truth does not give to a person (the reprojected static map
cannot show a person, so its pixels count against whatever stands behind it):

    .venv/bin/python bench/bench_dynamic.py --static-iou RUN_DIR SYNTH_DIR
    .venv/bin/python bench/bench_dynamic.py --map-check RUN_DIR [--frames 300 --seed 0]   # ghost / old_chair of a walking run's map Timings are
wall-clock on whatever machine runs it (printed in the header); compare them only within a run.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import surfels  # noqa: F401  (sets how OpenMP threads wait before torch loads; see surfels/omp_wait.py)
import numpy as np

from surfels import SLAMConfig, SurfelSLAM
from surfels.evaluation import ate_rmse

DEFAULT_TUM = Path(__file__).resolve().parents[2] / "shared" / "data" / "tum_fr1_xyz_250"


def frames_of(name: str, n: int, seed: int):
    if name == "tum":
        from objectfusion.datasets import DatasetConfig, open_dataset
        from surfels.trajectory import read_tum_trajectory

        ds = open_dataset(DEFAULT_TUM, DatasetConfig(max_frames=n or None))
        frames = list(ds)
        for f in frames:
            f.gt_pose = None
        stamps, poses = read_tum_trajectory(DEFAULT_TUM / "groundtruth.txt")
        return frames, ds.intrinsics, stamps, poses, None
    from objectfusion.synthetic import SyntheticSequence

    seq = SyntheticSequence(name, frames=n, seed=seq_seed(seed))
    return seq, seq.intrinsics, seq.timestamps, seq.poses, seq


def seq_seed(seed: int) -> int:
    return seed


def map_vs_truth(slam: SurfelSLAM, seq) -> dict:
    """Ghost and old-chair surfel counts of a synthetic run's final map (see the module docstring)."""
    import open3d as o3d
    import open3d.core as o3c

    from objectfusion.synthetic.scene import _soup, PlacedModel

    lay = seq.layout
    placed = list(lay.placed)
    chair_final = None
    if lay.pushed is not None:
        T_final = seq.mover_poses[lay.pushed.instance_id][-1]
        chair_final = PlacedModel(lay.pushed.model, T_final, lay.pushed.instance_id, lay.pushed.class_label)
        placed.append(chair_final)
    soup = _soup(placed)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3c.Tensor(soup.vertices), o3c.Tensor(soup.triangles))
    pos = slam.map.position.cpu().numpy().astype(np.float32)
    dist = scene.compute_distance(o3c.Tensor(pos)).numpy()
    ghost = dist > 0.05
    out = {"surfels": int(len(pos)), "ghost": int(ghost.sum())}
    if lay.pushed is not None:
        obj0 = next(o for o in seq.objects if o.instance_id == lay.pushed.instance_id)
        local = (pos - obj0.center) @ obj0.rotation
        inside = np.all(np.abs(local) <= obj0.extent / 2 + 0.02, axis=1)
        out["old_chair"] = int((inside & ghost).sum())
    return out


def apply_sets(cfg, sets: list[str]) -> None:
    """``section.field=value`` overrides of a SLAMConfig (values parsed as Python literals)."""
    import ast

    for kv in sets:
        key, value = kv.split("=", 1)
        *path, last = key.split(".")
        obj = cfg
        for p in path:
            obj = getattr(obj, p)
        setattr(obj, last, ast.literal_eval(value))


def run_once(name: str, n: int, seed: int, masked: bool, sets: list[str] = ()) -> dict:
    frames, K, gt_t, gt_P, seq = frames_of(name, n, seed)
    cfg = SLAMConfig()
    apply_sets(cfg, list(sets))
    cfg.initial_pose = "ground_truth" if seq is not None else "identity"
    cfg.motion_mask.enabled = masked
    if not masked:
        cfg.fusion.free_space_stable_frames = 0
    slam = SurfelSLAM(cfg, K)
    mask_ms, retrack_ms, track_ms, share, fails, retracked = [], [], [], [], 0, 0
    t0 = time.perf_counter()
    for f in frames:
        r = slam.step(f)
        fails += not r.tracking_ok
        s = r.stats
        if "ms_track" in s:
            track_ms.append(s["ms_track"])
        if "ms_dynamic_mask" in s:
            mask_ms.append(s["ms_dynamic_mask"])
            share.append(s.get("dynamic_pixels", 0) / slam.dynamic_mask.size)
            if s.get("dynamic_retracked"):
                retracked += 1
                retrack_ms.append(s["ms_dynamic"] - s["ms_dynamic_mask"])
    wall = time.perf_counter() - t0
    ts, P = slam.trajectory()
    res = {"data": name, "masked": masked, "ate_mm": 1e3 * ate_rmse(ts, P, gt_t, gt_P)["ate_rmse_m"], "fails": fails,
           "frames": len(ts), "mask_ms": float(np.mean(mask_ms)) if mask_ms else 0.0,
           "retrack_ms": float(np.mean(retrack_ms)) if retrack_ms else 0.0, "retracked": retracked,
           "track_ms": float(np.mean(track_ms)) if track_ms else 0.0,
           "masked_share": float(np.mean(share)) if share else 0.0, "max_share": float(np.max(share)) if share else 0.0,
           "mask_frames": int(np.count_nonzero(share)), "wall_s": wall,
           "coarse_skips": slam._masker.skipped if slam._masker is not None else 0}
    if seq is not None:
        res.update(map_vs_truth(slam, seq))
    return res


def static_iou(run_dir: Path, gt_dir: Path, skip_first: int = 10) -> dict:
    """Per-class IoU (global strategy) of a run folder's class masks against a synth folder's,
    over the pixels whose ground truth is not a person (COCO class 0), first frames skipped."""
    import json

    import cv2

    recs = sorted((json.loads(line) for line in (run_dir / "detections.jsonl").read_text().splitlines()),
                  key=lambda r: r["frame"])[skip_first:]
    inter: dict[int, int] = {}
    union: dict[int, int] = {}
    for r in recs:
        pred = cv2.imread(str(run_dir / "segmentation" / "global" / f"{r['frame']:06d}.png"), cv2.IMREAD_UNCHANGED)
        truth = cv2.imread(str(gt_dir / "labels" / "class" / f"{r['source_index']:06d}.png"), cv2.IMREAD_UNCHANGED)
        if pred is None or truth is None:
            raise FileNotFoundError(f"frame {r['frame']}: missing class mask in {run_dir} or {gt_dir}")
        keep = truth != 1  # class id + 1: 1 is a person
        for c in np.unique(truth[keep]):
            if c <= 1:
                continue
            p, t = (pred == c) & keep, (truth == c) & keep
            inter[int(c)] = inter.get(int(c), 0) + int((p & t).sum())
            union[int(c)] = union.get(int(c), 0) + int((p | t).sum())
    ious = {c: inter[c] / union[c] for c in inter if union[c]}
    return {"mean_iou": float(np.mean(list(ious.values()))) if ious else float("nan"), "iou": ious}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--static-iou", nargs=2, metavar=("RUN", "GT"), help="static objects' mean IoU outside person pixels")
    ap.add_argument("--map-check", metavar="RUN", help="ghost / old_chair surfels of a 'walking' run folder's map.surfels")
    ap.add_argument("--data", default="walking,multi,tum")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--modes", default="off,on", help="which runs: off (unmasked), on (masked), or both")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="SLAMConfig override for every run, e.g. motion_mask.resolve_from_first_pass=False")
    args = ap.parse_args()
    if args.map_check:
        import torch

        from objectfusion.synthetic import SyntheticSequence
        from surfels.map_io import load_map
        from surfels.trajectory import read_tum_trajectory

        run = Path(args.map_check)
        seq = SyntheticSequence("walking", frames=args.frames, seed=args.seed)
        holder = type("MapHolder", (), {})()
        holder.map = load_map(run / "map.surfels")
        # the run starts at the identity: move its map into the generator's world frame
        _, P = read_tum_trajectory(run / "trajectory.txt")
        A = torch.tensor(seq.poses[0] @ np.linalg.inv(P[0]))
        pos = holder.map.position
        pos.copy_((pos.double() @ A[:3, :3].T + A[:3, 3]).float())
        print(run, map_vs_truth(holder, seq))
        return
    if args.static_iou:
        r = static_iou(Path(args.static_iou[0]), Path(args.static_iou[1]))
        print(f"static mean IoU outside person pixels: {r['mean_iou']:.3f}", {k: round(v, 3) for k, v in sorted(r["iou"].items())})
        return
    print(f"# bench_dynamic on {platform.node()} ({platform.processor() or platform.machine()}), frames={args.frames} seed={args.seed}")
    cols = ["data", "masked", "ate_mm", "fails", "mask_ms", "track_ms", "retrack_ms", "retracked", "masked_share", "max_share",
            "mask_frames", "coarse_skips", "ghost",
            "old_chair", "surfels", "wall_s"]
    print(" ".join(f"{c:>12}" for c in cols), flush=True)
    for name in args.data.split(","):
        for masked in [m == "on" for m in args.modes.split(",")]:
            r = run_once(name, args.frames, args.seed, masked, args.set)
            print(" ".join(f"{(f'{r[c]:.3f}' if isinstance(r.get(c), float) else str(r.get(c, '-'))):>12}" for c in cols), flush=True)


if __name__ == "__main__":
    main()
