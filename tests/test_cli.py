"""The command-line contract: every command has --help; synth writes what info reads; eval ate."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from objectfusion.cli import build_parser, main
from surfels.trajectory import write_tum_trajectory

COMMANDS = [["synth"], ["info"], ["run"], ["batch"], ["eval"], ["eval", "ate"], ["eval", "run"], ["view"], ["export"], ["demo"]]


@pytest.mark.parametrize("cmd", COMMANDS, ids=lambda c: " ".join(c))
def test_every_command_has_help(cmd, capsys):
    with pytest.raises(SystemExit) as exc:
        main([*cmd, "--help"])
    assert exc.value.code == 0
    assert "usage: objectfusion" in capsys.readouterr().out


def test_parser_lists_the_commands():
    text = build_parser().format_help()
    for name in ("synth", "info", "run", "eval", "view", "export", "demo"):
        assert name in text


def test_synth_writes_a_sequence_that_info_reads(tmp_path, capsys):
    out = tmp_path / "s"
    assert main(["synth", str(out), "--scene", "single", "--frames", "4", "--seed", "3", "-q"]) == 0
    capsys.readouterr()
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["layout"] == "tum" and info["frames"] == 4 and info["resolution"] == "640x480"
    assert info["ground_truth_poses"] == 4 and info["intrinsics"]["fx"] == 525.0


def test_info_on_bad_dataset_is_a_clear_error(tmp_path, capsys):
    assert main(["info", str(tmp_path / "missing")]) == 2
    assert "dataset not found" in capsys.readouterr().err


def test_unknown_scene_is_rejected(tmp_path):
    with pytest.raises(SystemExit, match="unknown scene 'kitchen'"):
        main(["synth", str(tmp_path / "x"), "--scene", "kitchen"])


def test_eval_ate_of_a_rigidly_moved_copy_is_zero(tmp_path, capsys):
    rng = np.random.default_rng(0)
    t = np.arange(50) / 30.0
    poses = np.tile(np.eye(4), (50, 1, 1))
    poses[:, :3, 3] = np.cumsum(rng.normal(0, 0.01, (50, 3)), axis=0)
    moved = poses.copy()
    G = np.eye(4)
    G[:3, :3] = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    G[:3, 3] = [1, 2, 3]
    moved = G @ poses
    write_tum_trajectory(tmp_path / "gt.txt", t, poses)
    write_tum_trajectory(tmp_path / "est.txt", t, moved)
    assert main(["eval", "ate", str(tmp_path / "est.txt"), str(tmp_path / "gt.txt"), "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["pairs"] == 50 and m["ate_rmse_m"] < 1e-6 and m["rpe_trans_rmse_m"] < 1e-6
    # A 5 cm offset of one axis of every pose after frame 25 is not alignable away.
    moved[25:, 0, 3] += 0.05
    write_tum_trajectory(tmp_path / "est.txt", t, moved)
    assert main(["eval", "ate", str(tmp_path / "est.txt"), str(tmp_path / "gt.txt"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["ate_rmse_m"] > 0.01


def test_eval_ate_bad_file_names_it(tmp_path, capsys):
    (tmp_path / "bad.txt").write_text("1 2 3\n")
    (tmp_path / "gt.txt").write_text("")
    assert main(["eval", "ate", str(tmp_path / "bad.txt"), str(tmp_path / "gt.txt")]) == 2
    assert "bad.txt:1: expected 8 fields" in capsys.readouterr().err


def test_console_entry_point_runs():
    r = subprocess.run([sys.executable, "-m", "objectfusion", "--help"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "synth" in r.stdout
