"""The full fuzz run over every reader (#14 target: >= 2,000 generated bad inputs, zero tracebacks).

    python bench/bench_fuzz.py --cases 2500 --seed 0                   # drawn by hypothesis
    python bench/bench_fuzz.py --cases 2500 --seed 0 --engine seeded   # numpy-seeded mutations

Cases are damages of a valid file of each reader (dataset lists, PNG/JPEG frames, camera.json,
poses, replay detections, map.surfels, run-folder JSON files, configs, checkpoints): drawn by the
hypothesis strategies of tests/fuzz_strategies.py with a fixed seed and ``--cases`` examples, or
the numpy-seeded plan of tests/fuzz_inputs.py. Prints the outcome counts and every traceback or
unnamed error.
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from fuzz_inputs import cases, run_case  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=2500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--engine", choices=("hypothesis", "seeded"), default="hypothesis")
    args = ap.parse_args()
    logging.disable(logging.WARNING)
    root = Path(tempfile.mkdtemp(prefix="bench_fuzz_"))
    counts: collections.Counter = collections.Counter()
    per_target: dict = collections.defaultdict(collections.Counter)
    bad = []
    t0 = time.perf_counter()

    def record(r) -> None:
        counts[r.outcome] += 1
        per_target[r.target][r.outcome] += 1
        if r.outcome in ("traceback", "unnamed_error"):
            bad.append(r)

    if args.engine == "seeded":
        for t, f, m, rng, k in cases(args.cases, args.seed):
            record(run_case(t, root / f"c{k}", f, m, rng))
    else:
        import numpy as np
        from hypothesis import HealthCheck, given, seed, settings

        from fuzz_strategies import fuzz_cases

        # Every drawn case is recorded, none fails the hypothesis test: no shrinking, exactly
        # --cases examples (fixed seed, no example database).
        @seed(args.seed)
        @settings(max_examples=args.cases, database=None, deadline=None, suppress_health_check=list(HealthCheck))
        @given(case=fuzz_cases())
        def one(case):
            target, rel, damage = case
            k = sum(counts.values())
            record(run_case(target, root / f"c{k}", rel, damage, np.random.default_rng([args.seed, k])))

        one()
    for r in bad:
        print(f"--- {r.outcome}: {r.target} {r.file} {r.mutation}\n{r.detail}")
    print(json.dumps({"engine": args.engine, "cases": sum(counts.values()), "seed": args.seed, "outcomes": dict(counts),
                      "per_target": {k: dict(v) for k, v in per_target.items()},
                      "seconds": round(time.perf_counter() - t0, 1)}, indent=1))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
