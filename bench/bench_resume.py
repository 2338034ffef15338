"""Interrupt-and-resume benchmark (#14 target): a run stopped at a random moment by SIGINT or
kill -9, then resumed with ``--resume``, must end complete with the uninterrupted run's outputs
(same number of poses, ATE between the two trajectories within 0.5 mm, same set of objects).

    python bench/bench_resume.py --trials 10 --frames 24
    python bench/bench_resume.py --trials 10 --frames 24 --semantic default --poses ground_truth

Each trial starts ``objectfusion run`` as a subprocess on a synthetic scene (simulated detector),
waits a random time within the reference run's duration, sends the signal, then resumes until the
run is complete. Prints one line per trial and a JSON summary.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from objectfusion.synthetic import SyntheticSequence, write_sequence  # noqa: E402
from surfels.evaluation import evaluate_poses  # noqa: E402
from surfels.trajectory import read_tum_trajectory  # noqa: E402


SETTINGS: list[str] = []  # --set options of the chosen --semantic / --poses (set in main)


def cli(scene: Path, out: Path, frames: int, every: int, *extra: str) -> list[str]:
    return [sys.executable, "-m", "objectfusion", "run", str(scene), "--out", str(out), "--detector", "simulated",
            "--frames", str(frames), "-q", "--set", f"checkpoint.every_frames={every}", *SETTINGS, *extra]


def outputs(folder: Path) -> dict:
    t, poses = read_tum_trajectory(folder / "trajectory.txt")
    objects = json.loads((folder / "objects.json").read_text())["objects"]
    det = [json.loads(ln)["frame"] for ln in (folder / "detections.jsonl").read_text().splitlines()]
    return {"t": t, "poses": poses, "objects": sorted((o["id"], o["class_name"]) for o in objects), "det_frames": det,
            "summary": json.loads((folder / "summary.json").read_text())}


def compare(ref: dict, got: dict) -> dict:
    same_n = len(ref["poses"]) == len(got["poses"])
    ate = float("inf")
    if same_n:
        ate = float(evaluate_poses(got["t"], got["poses"], ref["t"], ref["poses"])["ate_rmse_m"])
    det = got["det_frames"]
    # the detection log continues the checkpointed one: no frame twice, none out of order
    det_ok = det == sorted(set(det))
    return {"poses": len(got["poses"]), "ate_mm": ate * 1e3, "objects_match": ref["objects"] == got["objects"],
            "detection_frames": len(det), "detection_log_ok": det_ok,
            "ok": same_n and ate < 5e-4 and ref["objects"] == got["objects"] and det_ok
            and got["summary"]["status"] == "complete"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=10, help="trials per signal (SIGINT and kill -9)")
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--every", type=int, default=4, help="checkpoint.every_frames")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", default=None, help="work folder (default: a temporary one)")
    ap.add_argument("--semantic", choices=("inline", "default"), default="inline",
                    help="inline: the semantic stage inline on every n-th frame (reproducible); default: the "
                         "default configuration's (asynchronous worker, keyframe selection)")
    ap.add_argument("--poses", choices=("tracking", "ground_truth"), default="tracking",
                    help="slam.pose_source (ground_truth: keyframes follow the true motion)")
    args = ap.parse_args()
    if args.semantic == "inline":
        SETTINGS.extend(["--set", "detection.asynchronous=false", "--set", "detection.selection=every_n"])
    SETTINGS.extend(["--set", f"slam.pose_source={args.poses}"])
    rnd = random.Random(args.seed)
    work = Path(args.work or tempfile.mkdtemp(prefix="bench_resume_"))
    scene = work / "scene"
    if not scene.exists():
        write_sequence(SyntheticSequence(preset="single", frames=args.frames, seed=args.seed, width=320, height=240),
                       scene, progress=False)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    ref_dir = work / "reference"
    t0 = time.perf_counter()
    subprocess.run(cli(scene, ref_dir, args.frames, args.every, "--overwrite"), cwd=ROOT, env=env, check=True)
    duration = time.perf_counter() - t0
    ref = outputs(ref_dir)
    ref_det = (ref_dir / "detections.jsonl").read_text().splitlines()
    frames_s = ref["summary"]["seconds"]  # the frame loop alone (start-up excluded)
    print(f"reference: {len(ref['poses'])} poses, objects {ref['objects']}, {duration:.1f} s "
          f"({frames_s:.1f} s in the frame loop)", flush=True)
    results = []
    for sig in (signal.SIGINT, signal.SIGKILL):
        for trial in range(args.trials):
            out = work / f"{sig.name}_{trial}"
            delay = rnd.uniform(0.02, 0.95) * frames_s
            for attempt in range(4):
                shutil.rmtree(out, ignore_errors=True)  # no summary.json of an earlier attempt
                proc = subprocess.Popen(cli(scene, out, args.frames, args.every, "--overwrite"), cwd=ROOT, env=env,
                                        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
                # the frame loop starts once summary.json exists
                while proc.poll() is None and not (out / "summary.json").is_file():
                    time.sleep(0.02)
                time.sleep(delay)
                proc.send_signal(sig)
                _, err = proc.communicate()
                stopped = json.loads((out / "summary.json").read_text()) if (out / "summary.json").is_file() else {}
                if stopped.get("status") != "complete":
                    break
                # the run was faster than the reference (less load): the signal came too late to
                # interrupt anything, so the trial is run again with half the delay
                delay /= 2
            resumes = 0
            while True:
                r = subprocess.run(cli(scene, out, args.frames, args.every, "--resume"), cwd=ROOT, env=env,
                                   capture_output=True, text=True)
                resumes += 1
                if r.returncode != 0 or resumes >= 3:
                    break
                if json.loads((out / "summary.json").read_text()).get("status") == "complete":
                    break
            row = {"signal": sig.name, "trial": trial, "attempts": attempt + 1, "delay_s": round(delay, 2), "exit": proc.returncode,
                   "stopped_status": stopped.get("status"), "stopped_last_frame": stopped.get("last_frame"),
                   "resume_exit": r.returncode, "resumed_from": None}
            if r.returncode == 0:
                got = outputs(out)
                row["resumed_from"] = got["summary"].get("resumed_from")
                row.update(compare(ref, got))
            else:
                row.update(ok=False, error=r.stderr[-500:])
            results.append(row)
            print(json.dumps(row), flush=True)
    ok = sum(r["ok"] for r in results)
    stopped_early = sum(r["stopped_status"] != "complete" for r in results)
    ates = [r["ate_mm"] for r in results if "ate_mm" in r]
    print(json.dumps({"trials": len(results), "complete_and_matching": ok, "stopped_before_the_end": stopped_early, "max_ate_mm": max(ates) if ates else None,
                      "frames": args.frames, "every_frames": args.every, "semantic": args.semantic, "poses": args.poses,
                      "reference_objects": ref["objects"], "reference_detection_frames": len(ref_det),
                      "machine": "2-core shared CPU, loaded"}, indent=1))
    return 0 if ok == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
