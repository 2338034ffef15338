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


def build(name: str, cells: list, timeout: int = 900) -> Path:
    nb = nbformat.v4.new_notebook()
    nb.cells = cells
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    path = HERE / name
    NotebookClient(nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(HERE)}}).execute()
    nbformat.write(nb, path)
    return path


NOTEBOOKS = {"02_target_maps.ipynb": TARGET_MAPS}

if __name__ == "__main__":
    wanted = sys.argv[1:] or list(NOTEBOOKS)
    for name in wanted:
        print("built", build(name, NOTEBOOKS[name]))
