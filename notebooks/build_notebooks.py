"""Build the notebooks from the cells below and execute them top to bottom, saving their outputs.

    .venv/bin/python notebooks/build_notebooks.py            # all notebooks, full size
    OBJECTFUSION_NB_FRAMES=40 .venv/bin/python notebooks/build_notebooks.py  # quick

The test suite executes the saved notebooks again with small frame counts (tests/test_notebooks.py).
"""

from __future__ import annotations

import sys
from pathlib import Path

import nbformat
from nbclient import NotebookClient

HERE = Path(__file__).resolve().parent


def md(text: str):
    return nbformat.v4.new_markdown_cell(text.strip())


def code(text: str):
    return nbformat.v4.new_code_cell(text.strip())


TARGET_MAPS = [
    md("""
# 02 — Target maps: MIX, reward and punish step by step

The paper's Algorithm 2 (MIX) fuses two sets of boxes: a same-label pair with IoU above the
threshold is **rewarded** (eq. 8: the boxes are averaged, the score raised by θ_conf = 1.06,
capped at 1); an unmatched box is **punished** (eq. 9: same box, score × θ_pun = 0.94). Boxes whose
score falls below the removal threshold are dropped. Algorithm 1 applies MIX per processed frame
between the detector's boxes, the global target map projected into the view, and the SLAM
prediction. This notebook shows each piece on small, hand-checkable numbers.
"""),
    code("""
import numpy as np
%matplotlib inline
import matplotlib.pyplot as plt
from matplotlib.patches import Rectangle

from objectfusion.targets.boxes import Box, iou_matrix
from objectfusion.targets.mix import mix, punish, reward

a = Box(100, 80, 60, 40, 0.70, "cup", 41, target_id=3)
b = Box(104, 84, 60, 44, 0.80, "cup", 41)
print("IoU(a, b) =", round(float(iou_matrix(np.array([a.xyxy]), np.array([b.xyxy]))[0, 0]), 3))
r = reward(a, b, theta_conf=1.06)
print("reward:", r.xywh, "score", round(r.score, 4), "= min(1, 1.06 * (0.70 + 0.80) / 2) =", round(min(1, 1.06 * 0.75), 4))
p = punish(a, theta_pun=0.94)
print("punish:", p.xywh, "score", round(p.score, 4), "= 0.70 * 0.94")
"""),
    code("""
fig, ax = plt.subplots(figsize=(5, 3.5))
for box, colour, name in ((a, "tab:blue", "A (map)"), (b, "tab:orange", "B (detector)"), (r, "tab:green", "reward(A, B)")):
    ax.add_patch(Rectangle((box.x_left, box.y_top), box.width, box.height, fill=False, lw=2, ec=colour, label=f"{name} {box.score:.2f}"))
ax.set_xlim(80, 190); ax.set_ylim(150, 60); ax.set_aspect("equal"); ax.legend(loc="lower right", fontsize=8)
ax.set_title("reward averages the two boxes")
plt.show()
"""),
    md("""
## MIX of two maps

Matching is one-to-one and greedy by IoU among same-label pairs. The unmatched `chair` of the
map and the unmatched `tv` of the detector are both punished; with θ = 1 (the paper's choice
when mixing Map_tmp with Map_local) targets out of view keep their score.
"""),
    code("""
map_a = [Box(100, 80, 60, 40, 0.70, "cup", 41, target_id=1), Box(300, 200, 80, 120, 0.60, "chair", 56, target_id=2)]
map_b = [Box(104, 84, 60, 44, 0.80, "cup", 41), Box(20, 20, 100, 60, 0.50, "tv", 62)]
for theta in (0.94, 1.0):
    out = mix(map_a, map_b, iou_threshold=0.5, theta_conf=1.06, theta_pun_a=theta, theta_pun_b=theta, removal_threshold=0.3)
    print(f"theta_pun = {theta}:", [(x.label, x.target_id, round(x.score, 3)) for x in out])
"""),
    md("""
## Scores over frames

A target seen by the detector in most frames climbs to 1; a false positive that appears once
decays by 0.94 per frame until it falls below the removal threshold (0.3 here) and is dropped:
it stays for 8 frames (0.5 · 0.94⁸ = 0.303) and is gone at the 9th (0.5 · 0.94⁹ = 0.285 < 0.3).
"""),
    code("""
rng = np.random.default_rng(0)
true_box = Box(200, 150, 80, 60, 0.6, "tv", 62, target_id=0)
ghost = Box(400, 50, 40, 40, 0.5, "cup", 41, target_id=1)
maps = [true_box, ghost]
history = {0: [], 1: []}
for frame in range(25):
    seen = rng.random() < 0.8  # the detector finds the tv in 80 % of the frames
    dets = [Box(202 + rng.normal(0, 2), 151 + rng.normal(0, 2), 80, 60, 0.7, "tv", 62)] if seen else []
    maps = mix(maps, dets, 0.5, 1.06, 0.94, 0.94, 0.3)
    maps = [m for m in maps if m.target_id >= 0]
    for tid in history:
        history[tid].append(next((m.score for m in maps if m.target_id == tid), np.nan))
fig, ax = plt.subplots(figsize=(6, 3))
ax.plot(history[0], "o-", label="tv (detected in ~80 % of frames)")
ax.plot(history[1], "s-", label="one-off false positive")
ax.axhline(0.3, color="grey", ls="--", label="removal threshold")
ax.set_xlabel("processed frame"); ax.set_ylabel("score"); ax.legend(fontsize=8)
plt.show()
print("the false positive stayed for", int(np.sum(~np.isnan(history[1]))), "frames")
"""),
    md("""
## The whole of Algorithm 1 on a synthetic scene

`GlobalTargetMap.update` runs steps (1)–(5) per processed frame with the frame's pose and depth.
Here with ground-truth poses and the simulated detector on the `multi` preset, scored at IoU 0.7
(eq. 19–21), the first 10 processed frames excluded as in the paper.
"""),
    code("""
import os, tempfile
from pathlib import Path
from detection import create
from objectfusion.metrics.detection import detection_scores
from objectfusion.synthetic import SyntheticSequence, write_sequence
from objectfusion.targets.target_map import GlobalTargetMap

frames = int(os.environ.get("OBJECTFUSION_NB_FRAMES", "120"))
scene = Path(tempfile.mkdtemp()) / "multi"
seq = SyntheticSequence(preset="multi", frames=frames, seed=0, width=320, height=240)
write_sequence(seq, scene)
detector = create("simulated", path=str(scene), seed=0)
targets = GlobalTargetMap()
raw, fused, gt = {}, {}, {}
for i in range(0, len(seq), 4):
    f = seq[i]
    dets = detector.detect(f.color, frame_index=i)
    raw[i] = dets
    fused[i] = [b.to_detection(i) for b in targets.update(dets, f.depth, f.gt_pose, seq.intrinsics, i)]
    gt[i] = [dict(b, score=1.0) for b in f.extras["boxes"]]
for name, pred in (("raw", raw), ("fused", fused)):
    s = detection_scores(pred, gt, iou=0.7, skip_first=10)
    print(f"{name:5s} precision {s['precision']:.3f} recall {s['recall']:.3f} F {s['f']:.3f} ({s['frames']} frames)")
"""),
]


QUICKSTART = [
    md("""
# 01 — Quickstart: a synthetic scene end to end

Generate the default synthetic scene (the `multi` preset: a table with a laptop, cup, bottle and
book, two chairs, a plant and a tv), run SLAM + the simulated detector + target fusion + surfel
labelling on it, and score tracking, detection and segmentation against the ground truth.
`OBJECTFUSION_NB_FRAMES` sets the length (the test suite runs this notebook with a few frames).
"""),
    code("""
import json, os, tempfile
from pathlib import Path
import numpy as np
import cv2
%matplotlib inline
import matplotlib.pyplot as plt

from objectfusion.config import load_run_config
from objectfusion.evaluation import evaluate_run, format_report
from objectfusion.run import run
from objectfusion.synthetic import SyntheticSequence, write_sequence

frames = int(os.environ.get("OBJECTFUSION_NB_FRAMES", "120"))
work = Path(tempfile.mkdtemp())
scene = write_sequence(SyntheticSequence(preset="multi", frames=frames, seed=0, width=320, height=240), work / "scene")
sorted(p.name for p in scene.iterdir())
"""),
    code("""
config = load_run_config(overrides=["detection.detector=simulated", "output.progress=false"])
result = run(str(scene), work / "run", config)
print(json.dumps({k: result.summary[k] for k in ("frames", "fps", "tracking_failures", "surfels", "processed_frames")}, indent=1))
print({k: round(v, 1) for k, v in result.summary["timings_ms"].items()})
"""),
    code("""
metrics = evaluate_run(work / "run", str(scene), skip_first=min(10, frames // 8))
print(format_report(metrics))
"""),
    md("## What the map segments, next to the ground truth"),
    code("""
records = [json.loads(l) for l in (work / "run" / "detections.jsonl").read_text().splitlines()]
last = records[-1]["frame"]
rgb = cv2.cvtColor(cv2.imread(str(scene / "rgb" / f"{last:06d}.png")), cv2.COLOR_BGR2RGB)
pred = cv2.cvtColor(cv2.imread(str(work / "run" / "segmentation" / "global" / f"{last:06d}_color.png")), cv2.COLOR_BGR2RGB)
gt = cv2.imread(str(scene / "labels" / "class" / f"{last:06d}.png"), cv2.IMREAD_UNCHANGED)
fig, ax = plt.subplots(1, 3, figsize=(12, 3.2))
for a, img, title in zip(ax, (rgb, pred, gt), ("colour", "reprojected labelled map (global)", "ground-truth classes")):
    a.imshow(img, cmap="tab20" if img.ndim == 2 else None); a.set_title(title); a.axis("off")
plt.show()
"""),
    code("""
from surfels.evaluation import associate, umeyama_alignment
from surfels.trajectory import read_tum_trajectory
t_est, P_est = read_tum_trajectory(work / "run" / "trajectory.txt")
t_gt, P_gt = read_tum_trajectory(scene / "groundtruth.txt")
i_est, i_gt = associate(t_est, t_gt)
R, t, _ = umeyama_alignment(P_est[i_est, :3, 3], P_gt[i_gt, :3, 3])  # the SE(3) alignment ATE uses
est = P_est[i_est, :3, 3] @ R.T + t
gt_xyz = P_gt[i_gt, :3, 3]
fig, ax = plt.subplots(figsize=(5, 4))
ax.plot(gt_xyz[:, 0], gt_xyz[:, 1], "k-", lw=4, alpha=0.25, label="ground truth")
ax.plot(est[:, 0], est[:, 1], "r-", lw=1, label="estimate, SE(3)-aligned")
ax.set_xlabel("x (m)"); ax.set_ylabel("y (m)"); ax.set_aspect("equal"); ax.legend(fontsize=8)
ax.set_title("camera path seen from above (world z is up)")
plt.show()
objects = json.loads((work / "run" / "objects.json").read_text())["objects"]
[(o["id"], o["class_name"], o["n_surfels"]) for o in objects]
"""),
]

# shown as a picture: the whole 250-frame run takes minutes, more than this notebook's run
TUM_OBJECTS_NOTE = """
## The objects of the whole sample, checked by reprojection

The 3D boxes of `objects.json` of a full 250-frame run (`objectfusion run ../shared/data/tum_fr1_xyz_250
--out DIR`) drawn with the run's trajectory into frames 0, 80, 160 and 240
(`bench/reproject_objects.py`; the README's *Objects on real recordings* says which desk objects
are found and which are not):

![TUM objects reprojected](../docs/tum_objects.jpg)
"""

REAL_DATA = [
    md("""
# 03 — Real data: the TUM fr1/xyz sample with NanoDet

Runs the bundled NanoDet detector and the surfel SLAM on the real TUM RGB-D `freiburg1_xyz`
frames (a desk with a monitor, keyboard, mouse, cups and books), then compares the estimated
trajectory with the motion-capture ground truth and looks at what the map labelled. No ground-truth
boxes exist for these frames, so detection is judged by flicker: how long targets persist.
The sample is the 250-frame copy kept beside the repository (`../../shared/data/tum_fr1_xyz_250`,
CC BY 4.0, Sturm et al. 2012); point `OBJECTFUSION_TUM` elsewhere for a full TUM sequence.
"""),
    code("""
import json, os, tempfile
from pathlib import Path
import numpy as np
import cv2
%matplotlib inline
import matplotlib.pyplot as plt

from objectfusion.config import load_run_config
from objectfusion.evaluation import evaluate_run, format_report
from objectfusion.metrics.detection import chain_tracks, track_persistence
from objectfusion.run import run

data = Path(os.environ.get("OBJECTFUSION_TUM", Path.cwd().resolve().parents[1] / "shared" / "data" / "tum_fr1_xyz_250"))
frames = int(os.environ.get("OBJECTFUSION_NB_FRAMES", "120"))
repo = Path.cwd().resolve().parent
config = load_run_config([repo / "configs" / "tum.yaml"], [f"dataset.max_frames={frames}", "output.progress=false"])
work = Path(tempfile.mkdtemp())
result = run(str(data), work / "run", config)
print(json.dumps({k: result.summary[k] for k in ("frames", "fps", "tracking_failures", "surfels")}))
print(format_report(evaluate_run(work / "run", str(data))))
"""),
    code("""
records = [json.loads(l) for l in (work / "run" / "detections.jsonl").read_text().splitlines()]
raw = {r["frame"]: r["raw"] for r in records}
fused_ids = {r["frame"]: [b["target_id"] for b in r["fused"]] for r in records}
raw_ids = chain_tracks(raw, iou=0.5)
n = min(10, max(2, len(records) // 3))
print(f"persistent over {n} consecutive processed frames:")
print("  raw  ", track_persistence(raw_ids, n))
print("  fused", track_persistence(fused_ids, n))
"""),
    code("""
last = records[-1]
frame_path = sorted((data / "rgb").iterdir())[last["source_index"]]
rgb = cv2.cvtColor(cv2.imread(str(frame_path)), cv2.COLOR_BGR2RGB)
boxed = rgb.copy()
for b in last["fused"]:
    x0, y0, x1, y1 = (int(round(v)) for v in (b["x_left"], b["y_top"], b["x_left"] + b["width"], b["y_top"] + b["height"]))
    cv2.rectangle(boxed, (x0, y0), (x1, y1), (255, 60, 0), 2)
    cv2.putText(boxed, f"{b['class_name']} #{b['target_id']}", (x0, max(12, y0 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 60, 0), 1)
seg = cv2.cvtColor(cv2.imread(str(work / "run" / "segmentation" / "global" / f"{last['frame']:06d}_color.png")), cv2.COLOR_BGR2RGB)
fig, ax = plt.subplots(1, 2, figsize=(11, 4))
ax[0].imshow(boxed); ax[0].set_title("fused detections"); ax[0].axis("off")
ax[1].imshow(seg); ax[1].set_title("labelled map reprojected"); ax[1].axis("off")
plt.show()
[(o["id"], o["class_name"], o["n_surfels"]) for o in json.loads((work / "run" / "objects.json").read_text())["objects"]]
"""),
    md(TUM_OBJECTS_NOTE),
]


def build(name: str, cells: list, timeout: int = 900) -> Path:
    nb = nbformat.v4.new_notebook()
    nb.cells = cells
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    path = HERE / name
    NotebookClient(nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(HERE)}}).execute()
    nbformat.write(nb, path)
    return path


NOTEBOOKS = {"01_quickstart.ipynb": QUICKSTART, "02_target_maps.ipynb": TARGET_MAPS, "03_real_data.ipynb": REAL_DATA}

if __name__ == "__main__":
    wanted = sys.argv[1:] or list(NOTEBOOKS)
    for name in wanted:
        print("built", build(name, NOTEBOOKS[name]))
