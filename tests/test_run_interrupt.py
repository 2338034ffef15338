"""A run stopped by SIGINT keeps its work, says so in summary.json, exits 130, and --resume
finishes it with the outputs of an uninterrupted run (#14)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from objectfusion.config import load_run_config
from objectfusion.run import run
from objectfusion.run_folder.read import RunFolder
from surfels.trajectory import read_tum_trajectory

ROOT = Path(__file__).resolve().parents[1]
FRAMES = 12
OPTIONS = ["--detector", "none", "--frames", str(FRAMES), "-q", "--set", "checkpoint.every_frames=3"]


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "objectfusion", "run", "synthetic:single", *args]


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    t0 = time.monotonic()
    while not path.exists():
        if proc.poll() is not None:
            raise AssertionError(f"run ended (rc {proc.returncode}) before {path} appeared: {proc.stderr.read()}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            raise AssertionError(f"{path} did not appear within {timeout} s")
        time.sleep(0.05)


def test_sigint_saves_a_whole_run_folder_and_resume_matches(tmp_path):
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(_cli("--out", str(out), *OPTIONS), cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(out / "checkpoints" / "000003", proc)  # the signal handler is in place by then
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["reason"] == "SIGINT"
    last = summary["last_frame"]
    assert 2 <= last < FRAMES - 1, summary
    # everything done so far is on disk and readable
    folder = RunFolder(out)
    _, poses = folder.trajectory()
    assert len(poses) == last + 1 == summary["frames"]
    assert len(folder.load_map()) == summary["surfels"] > 0
    assert (out / "checkpoints" / f"{last + 1:06d}" / "manifest.json").is_file()
    assert "--resume" in err

    # a second run into the folder is refused, naming it
    again = subprocess.run(_cli("--out", str(out), *OPTIONS), cwd=ROOT, env=env, capture_output=True, text=True)
    assert again.returncode == 2 and str(out) in again.stderr and "--resume" in again.stderr

    done = subprocess.run(_cli("--out", str(out), "--resume", *OPTIONS), cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "complete" and summary["resumed_from"] == last + 1
    assert summary["frames"] == FRAMES and not (out / "checkpoints").exists()

    # the same run without interruption, in-process
    config = load_run_config([], ["detection.detector=none", f"dataset.max_frames={FRAMES}", "output.progress=false"])
    ref = tmp_path / "ref"
    run("synthetic:single", ref, config)
    t_ref, p_ref = read_tum_trajectory(ref / "trajectory.txt")
    t_res, p_res = read_tum_trajectory(out / "trajectory.txt")
    assert len(p_res) == len(p_ref) == FRAMES
    np.testing.assert_array_equal(t_res, t_ref)
    assert np.abs(p_res[:, :3, 3] - p_ref[:, :3, 3]).max() < 5e-4  # the 0.5 mm
    assert len(RunFolder(out).load_map()) == len(RunFolder(ref).load_map())


def test_sigterm_saves_and_exits_143(tmp_path):
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(_cli("--out", str(out), *OPTIONS), cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(out / "checkpoints" / "000003", proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["reason"] == "SIGTERM"
    assert len(RunFolder(out).trajectory()[1]) == summary["last_frame"] + 1


def test_second_sigint_exits_at_once():
    script = (
        "import os, signal, sys, time\n"
        "from objectfusion.run.stop_signals import StopRequest\n"
        "with StopRequest() as stop:\n"
        "    os.kill(os.getpid(), signal.SIGINT)\n"
        "    time.sleep(0.2)\n"
        "    print('first:', stop.signal_name, flush=True)\n"
        "    os.kill(os.getpid(), signal.SIGINT)\n"
        "    time.sleep(5)\n"
        "    print('not reached', flush=True)\n"
    )
    proc = subprocess.run([sys.executable, "-c", script], cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 130
    assert "first: SIGINT" in proc.stdout and "not reached" not in proc.stdout
    assert "exiting without saving" in proc.stderr


@pytest.mark.parametrize("flag", [None, "--overwrite"])
def test_run_into_a_folder_with_a_run(tmp_path, flag, capsys):
    from objectfusion.cli import main

    out = tmp_path / "r"
    out.mkdir()
    (out / "summary.json").write_text('{"status": "complete"}')
    (out / "notes.txt").write_text("mine")
    (out / "segmentation").mkdir()
    (out / "segmentation" / "keep.png").write_bytes(b"x")
    args = ["run", "synthetic:single", "--out", str(out), "--detector", "none", "--frames", "2", "-q"]
    rc = main(args + ([flag] if flag else []))
    if flag is None:
        assert rc == 2
        err = capsys.readouterr().err
        assert str(out) in err and "already holds a run" in err
        assert json.loads((out / "summary.json").read_text()) == {"status": "complete"}
    else:
        assert rc == 0
        assert json.loads((out / "summary.json").read_text())["frames"] == 2
    # files the run does not own are never touched
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "segmentation" / "keep.png").read_bytes() == b"x"


@pytest.mark.parametrize("command", [["view"], ["export", "--format", "ply", "--out", "OUT"], ["eval", "run", "--gt", "synthetic:single"]],
                         ids=["view", "export", "eval"])
def test_commands_on_a_folder_that_is_not_a_run_folder_say_so(tmp_path, command, capsys):
    from objectfusion.cli import main

    folder = tmp_path / "photos"
    folder.mkdir()
    (folder / "cat.jpg").write_bytes(b"\xff\xd8")
    args = [a.replace("OUT", str(tmp_path / "o")) for a in command]
    rc = main([args[0], *args[1:2], str(folder), *args[2:]] if args[0] == "eval" else [args[0], str(folder), *args[1:]])
    assert rc == 2
    err = capsys.readouterr().err
    assert f"{folder} is not a run folder" in err
