"""Bad input everywhere (#14): a fast subset of the seeded mutation fuzzing of every reader
(tests/fuzz_inputs.py; the full run is bench/bench_fuzz.py). Every damaged file ends in the
project's own error naming it, never a traceback."""

from __future__ import annotations

import logging

import pytest

from fuzz_inputs import TARGETS, cases, run_case
from objectfusion.run_folder.read import RunFolder, RunFolderError


def test_fuzz_subset_gives_named_errors_never_tracebacks(tmp_path):
    logging.disable(logging.WARNING)
    try:
        results = [run_case(t, tmp_path / f"c{k}", f, m, rng) for t, f, m, rng, k in cases(160, seed=1)]
    finally:
        logging.disable(logging.NOTSET)
    bad = [r for r in results if r.outcome in ("traceback", "unnamed_error")]
    assert not bad, "\n\n".join(f"{r.target} {r.file} {r.mutation}: {r.detail}" for r in bad[:3])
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
