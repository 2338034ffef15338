"""Bad input everywhere (#14): a fast subset of the fuzzing of every reader, cases drawn by
hypothesis (tests/fuzz_strategies.py over tests/fuzz_inputs.py's readers; the full run is
bench/bench_fuzz.py). Every damaged file ends in the
project's own error naming it, never a traceback."""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

from fuzz_inputs import TARGETS, run_case
from fuzz_strategies import fuzz_cases
from objectfusion.run_folder.read import RunFolder, RunFolderError


def test_fuzz_subset_gives_named_errors_never_tracebacks():
    """160 hypothesis-drawn cases (derandomised, no example database: the same cases on every
    run and in CI); a failing case is shrunk to a small damage before it is reported."""
    results = []

    @settings(max_examples=160, derandomize=True, database=None, deadline=None, print_blob=False,
              suppress_health_check=list(HealthCheck))
    @given(case=fuzz_cases())
    def one(case):
        target, rel, damage = case
        with tempfile.TemporaryDirectory() as tmp:
            r = run_case(target, Path(tmp) / "c", rel, damage, np.random.default_rng(0))
        results.append(r)
        assert r.outcome not in ("traceback", "unnamed_error"), f"{r.target} {r.file} {r.mutation}: {r.detail}"

    logging.disable(logging.WARNING)
    try:
        one()
    finally:
        logging.disable(logging.NOTSET)
    assert len(results) >= 160
    assert {r.target for r in results} == {t.name for t in TARGETS}
    assert sum(r.outcome == "own_error" for r in results) > len(results) // 2


@pytest.mark.parametrize("damage", [b"", b"PK\x03\x04garbage", None])
def test_damaged_map_surfels_gives_the_named_error(tmp_path, damage):
    from fuzz_inputs import make_map

    make_map(tmp_path)
    p = tmp_path / "map.surfels"
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2] if damage is None else damage)
    with pytest.raises(RunFolderError, match=r"map\.surfels"):
        RunFolder(tmp_path).load_map()


def test_a_torn_last_line_of_detections_is_left_out_but_a_bad_middle_line_is_named(tmp_path):
    from fuzz_inputs import make_run

    make_run(tmp_path)
    p = tmp_path / "detections.jsonl"
    whole = p.read_text()
    p.write_text(whole + whole[: len(whole) // 2])  # killed while writing the second line
    assert [d.frame for d in RunFolder(tmp_path).detections()] == [0]
    p.write_text(whole[: len(whole) // 2] + "\n" + whole)
    with pytest.raises(RunFolderError, match=r"detections\.jsonl:1: not valid JSON"):
        RunFolder(tmp_path).detections()
