"""objectfusion batch: spec expansion and stable names, failure isolation, skip-and-resume, the
report's content, the top-down thumbnail, and the local Ray path."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from surfels.evaluation import ate_rmse
from surfels.trajectory import read_tum_trajectory

from objectfusion.batch.driver import run_batch
from objectfusion.batch.recording import BATCH_RECORD_FILE, run_status
from objectfusion.batch.specs import recordings
from objectfusion.batch.thumbnail import render_topdown
from objectfusion.cli import main
from objectfusion.config import load_run_config
from objectfusion.datasets import DatasetConfig, DatasetError, open_dataset

FRAMES = 3


def _config(**extra):
    sets = [f"dataset.max_frames={FRAMES}", "detection.detector=none", "output.progress=false"]
    sets += [f"{k}={v}" for k, v in extra.items()]
    return load_run_config([], sets)


def test_specs_expand_list_files_and_names_are_stable(tmp_path):
    for d in ("a/seq", "b/seq", "c/fr1"):
        (tmp_path / d).mkdir(parents=True)
    (tmp_path / "office.bag").write_bytes(b"")
    (tmp_path / "more.txt").write_text("# nested list\nc/fr1\n")
    (tmp_path / "list.txt").write_text("# recordings\n\na/seq\nb/seq\n  office.bag  \nsynthetic:multi\nmore.txt\na/seq\n")
    recs = recordings([str(tmp_path / "list.txt"), "synthetic:single"])
    specs = [r.spec for r in recs]
    assert specs == [str(tmp_path / "a/seq"), str(tmp_path / "b/seq"), str(tmp_path / "office.bag"),
                     "synthetic:multi", str(tmp_path / "c/fr1"), "synthetic:single"]  # duplicate a/seq dropped
    names = [r.name for r in recs]
    assert names[2:] == ["office", "synthetic-multi", "fr1", "synthetic-single"]
    # Two folders named "seq": both get a suffix from their path, the same on every call.
    assert names[0].startswith("seq-") and names[1].startswith("seq-") and names[0] != names[1]
    assert [r.name for r in recordings([str(tmp_path / "list.txt"), "synthetic:single"])] == names
    (tmp_path / "bad.txt").write_text("a/seq\nnot/here\n")
    with pytest.raises(DatasetError, match=r"bad\.txt:2: 'not/here' not found"):
        recordings([str(tmp_path / "bad.txt")])


def test_topdown_shows_the_highest_surfel_with_the_camera_right_to_the_right():
    # Camera at the origin looking along +z with image-down = world +y: the floor is y = 1.
    # Floor red where x < 0, blue where x > 0; a green patch 0.5 m above the floor at the centre.
    g = np.linspace(-1, 1, 81)
    x, z = np.meshgrid(g, g + 2)
    floor = np.stack([x.ravel(), np.ones(x.size), z.ravel()], axis=1)
    colors = np.where((floor[:, 0] < 0)[:, None], [[1.0, 0, 0]], [[0, 0, 1.0]])
    patch = floor[(np.abs(floor[:, 0]) < 0.1) & (np.abs(floor[:, 2] - 2) < 0.1)] - [0, 0.5, 0]
    pts = np.vstack([floor, patch])
    cols = np.vstack([colors, np.tile([[0, 1.0, 0]], (len(patch), 1))])
    img = render_topdown(pts, cols, np.eye(4)[None], size=64)
    assert tuple(img[32, 10]) == (255, 0, 0) and tuple(img[32, 54]) == (0, 0, 255)
    assert tuple(img[32, 32]) == (0, 255, 0)
    # Far (z = 3) is at the top of the image: the green patch sits in the middle of the z range.
    assert tuple(img[5, 10]) == (255, 0, 0)


@pytest.mark.slow
def test_batch_isolates_a_failure_skips_finished_and_reruns_unfinished(tmp_path):
    out = tmp_path / "out"
    (tmp_path / "empty").mkdir()  # no dataset layout: this recording fails in its worker
    specs = ["synthetic:single", str(tmp_path / "empty")]
    result = run_batch(specs, out, _config(), workers=2, progress=False)
    assert result.ran == ["synthetic-single", "empty"] and result.skipped == []
    assert run_status(out / "synthetic-single") == "complete"
    [failed] = result.failed
    assert failed["name"] == "empty" and "unknown dataset layout" in failed["error"]
    assert "DatasetError" in json.loads((out / "empty" / BATCH_RECORD_FILE).read_text())["traceback"]

    rows = list(csv.DictReader((out / "report.csv").open()))
    assert [r["name"] for r in rows] == ["synthetic-single", "empty"]
    ok, bad = rows
    summary = json.loads((out / "synthetic-single" / "summary.json").read_text())
    assert ok["status"] == "complete" and ok["frames"] == str(FRAMES) == str(summary["frames"])
    assert ok["surfels"] == str(summary["surfels"]) and ok["tracking_failures"] == "0"
    assert ok["objects"] == "0" and ok["thumbnail"] == "synthetic-single/map_topdown.png"
    # The report's ATE is the run's trajectory against the generator's ground truth.
    gt_t, gt_T = open_dataset("synthetic:single", DatasetConfig(max_frames=FRAMES)).ground_truth()
    est_t, est_T = read_tum_trajectory(out / "synthetic-single" / "trajectory.txt")
    assert float(ok["ate_rmse_mm"]) == pytest.approx(ate_rmse(est_t, est_T, gt_t, gt_T)["ate_rmse_m"] * 1000, abs=0.006)
    assert bad["status"] == "failed" and "unknown dataset layout" in bad["error"] and bad["frames"] == ""
    page = (out / "report.html").read_text()
    assert "1 of 2 recordings complete, 1 not: empty" in page
    assert page.count("data:image/png;base64,") == 1 and "unknown dataset layout" in page

    # Re-run: the finished recording is skipped (its files untouched), the failed one is retried,
    # and a recording whose folder holds an unfinished run (no summary) is run again.
    stamp = (out / "synthetic-single" / "summary.json").stat().st_mtime_ns
    (out / "synthetic-multi").mkdir()
    (out / "synthetic-multi" / "config.yaml").write_text("partial: true\n")
    result = run_batch(specs + ["synthetic:multi"], out, _config(), workers=2, progress=False)
    assert result.skipped == ["synthetic-single"] and result.ran == ["empty", "synthetic-multi"]
    assert (out / "synthetic-single" / "summary.json").stat().st_mtime_ns == stamp
    assert run_status(out / "synthetic-multi") == "complete"
    assert "partial" not in (out / "synthetic-multi" / "config.yaml").read_text()
    rows = list(csv.DictReader((out / "report.csv").open()))
    assert [(r["name"], r["status"]) for r in rows] == [
        ("synthetic-single", "complete"), ("empty", "failed"), ("synthetic-multi", "complete")]


def test_batch_command_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["batch", "--help"])
    assert exc.value.code == 0 and "--ray" in capsys.readouterr().out
    assert main(["batch", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert "not found" in capsys.readouterr().err


@pytest.mark.slow
def test_batch_on_a_local_ray_instance(tmp_path):
    ray = pytest.importorskip("ray")
    # --ray auto with batch.ray_num_cpus=2: the batch starts a local Ray instance of 2 CPUs, runs
    # one task per recording on it, and shuts it down.
    specs = ["synthetic:single", "synthetic:multi"]
    config = _config(**{"batch.ray_num_cpus": 2, "batch.cpus_per_recording": 1})
    result = run_batch(specs, tmp_path / "ray", config, ray="auto", progress=False)
    assert not ray.is_initialized()
    assert [r["status"] for r in result.rows] == ["complete", "complete"]
    for name in ("synthetic-single", "synthetic-multi"):
        summary = json.loads((tmp_path / "ray" / name / "summary.json").read_text())
        assert summary["frames"] == FRAMES
    assert all(r["ate_rmse_mm"] != "" for r in result.rows)


def test_a_worker_that_dies_fails_only_its_recording(tmp_path):
    """A recording that kills its worker process (here: os._exit from the config's dataset hook)
    is recorded as failed with the exit code; the next recording still runs on a fresh worker."""
    from objectfusion.batch.local_pool import run_jobs
    from objectfusion.batch.recording import Job

    from batch_helpers import ExitingConfig

    done = []
    jobs = [Job("synthetic:nope", "dies", str(tmp_path / "dies"), ExitingConfig(), 1),
            Job("synthetic:nope", "after", str(tmp_path / "after"), _config(), 1)]
    run_jobs(jobs, 1, done.append)
    assert [r["name"] for r in done] == ["dies", "after"]
    assert done[0]["error"] == "worker process died without a result: exit code 3"
    assert json.loads((tmp_path / "dies" / BATCH_RECORD_FILE).read_text())["status"] == "failed"
    assert "unknown synthetic scene" in done[1]["error"]  # ran, in a new worker, and failed normally
