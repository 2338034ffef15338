"""``objectfusion demo``: the whole pipeline on the embedded synthetic scene, scored against its
ground truth. Nothing is downloaded: the scene is generated from a seed."""

from __future__ import annotations

from pathlib import Path

from objectfusion.config import load_run_config
from objectfusion.evaluation import evaluate_run, format_report
from objectfusion.run import run
from objectfusion.synthetic import SyntheticSequence, write_sequence


def run_demo(out: Path, frames: int = 300, seed: int = 0, quiet: bool = False) -> dict:
    """Generate scene ``multi`` into OUT/scene, run into OUT/run, evaluate; returns the metrics."""
    out = Path(out)
    scene = out / "scene"
    say = (lambda *a: None) if quiet else print
    say(f"[1/3] rendering the synthetic multi-object scene ({frames} frames, seed {seed}) -> {scene}")
    write_sequence(SyntheticSequence(preset="multi", frames=frames, seed=seed, noise=True), scene, progress=not quiet)
    config = load_run_config(overrides=["detection.detector=simulated", f"output.progress={'false' if quiet else 'true'}"])
    say(f"[2/3] running SLAM + simulated detector + target fusion + labelling -> {out / 'run'}")
    # the demo owns its folder: a second demo replaces the first one's run
    result = run(str(scene), out / "run", config, overwrite=True)
    say(f"      {result.summary['frames']} frames at {result.summary['fps']:.1f} frames/s")
    say("[3/3] evaluating against the ground truth")
    metrics = evaluate_run(out / "run", str(scene))
    metrics["fps"] = result.summary["fps"]
    say(format_report(metrics))
    say(f"outputs: {out / 'run'} (view with: objectfusion view {out / 'run'})")
    return metrics
