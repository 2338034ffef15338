"""Ground-truth consistency of the datasets: warp frame i's depth into frame i+5 with the
ground-truth poses and intrinsics, report the median depth residual (metres).

    .venv/bin/python bench/bench_warp_residual.py [--tum PATH]

A pose-convention, rotation-transpose or focal-length error shows up as centimetres; exact data
gives well under a millimetre. The TUM sample's residual is bounded by sensor noise, the
motion-capture calibration and the unsynchronised RGB/depth shutters.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from objectfusion.datasets import open_dataset
from objectfusion.datasets.consistency import depth_warp_residual

REPO = Path(__file__).resolve().parents[1]


def residuals(spec: str, pairs: list[int], gap: int = 5) -> list[float]:
    ds = open_dataset(spec)
    return [depth_warp_residual(ds[i], ds[i + gap], ds.intrinsics)[0] for i in pairs if i + gap < len(ds)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tum", default=str(REPO.parent / "shared" / "data" / "tum_fr1_xyz_250"))
    args = ap.parse_args()
    from objectfusion.datasets import DatasetConfig  # noqa: F401

    rows = []
    if Path(args.tum).is_dir():
        r = residuals(args.tum, list(range(0, 240, 20)))
        rows.append(("TUM fr1/xyz sample (real)", r))
    import tempfile

    from objectfusion.synthetic import SyntheticSequence, write_sequence

    with tempfile.TemporaryDirectory() as tmp:
        for noise in (False, True):
            out = Path(tmp) / f"multi_{noise}"
            write_sequence(SyntheticSequence(preset="multi", frames=60, seed=0, noise=noise), out)
            rows.append((f"synthetic multi, written to disk, noise={'on' if noise else 'off'}", residuals(str(out), list(range(0, 50, 10)))))
    print(f"{'dataset':<52} {'pairs':>5} {'median residual (mm)':>22} {'max over pairs (mm)':>20}")
    for name, r in rows:
        print(f"{name:<52} {len(r):>5} {np.median(r) * 1000:>22.3f} {np.max(r) * 1000:>20.3f}")


if __name__ == "__main__":
    main()
