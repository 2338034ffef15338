"""Hypothesis strategies for the fuzzing of every reader (#14): a case is one file of a valid input
of one reader (:data:`fuzz_inputs.TARGETS`) and one damage to it, drawn by hypothesis so that a
failing case shrinks to a small one (a short truncation, one flipped byte, ...).

The damages are those of :mod:`fuzz_inputs` with their parameters drawn here: empty file,
truncation at a drawn point, drawn random bytes, drawn byte flips, non-UTF-8 bytes at a drawn
place, a number replaced by NaN / infinity, a JSON value of the wrong type, an image of another
size or dtype, a broken JSON line, arrays of an archive changed, and the path turned into a
folder, a symlink loop or nothing. The mutations that walk a parsed document (JSON values, npz
arrays) take a drawn seed for their choices.

Used by tests/test_fuzz_inputs.py (a fast subset, derandomised) and bench/bench_fuzz.py (the
full run, a fixed seed and >= 2,000 examples).
"""

from __future__ import annotations

from typing import Callable

import cv2
import numpy as np
from hypothesis import strategies as st

import fuzz_inputs as fi
from fuzz_inputs import TARGETS, Target

Mutation = Callable[[bytes, np.random.Generator, object], bytes]


def _named(name: str, fn: Mutation) -> Mutation:
    fn.__name__ = f"_mut_{name}"  # run_case reports the name after the "_mut_" prefix
    return fn


def _at(fraction: float, n: int) -> int:
    return min(n, int(fraction * (n + 1)))


fractions = st.floats(0.0, 1.0, allow_nan=False)

empty = st.just(_named("empty", lambda data, rng, path: b""))
truncation = fractions.map(lambda f: _named("truncate", lambda data, rng, path: data[: _at(f, len(data)) if data else 0]))
random_bytes = st.binary(min_size=1, max_size=256).map(lambda b: _named("random", lambda data, rng, path: b))


def _flip(flips):
    def fn(data, rng, path):
        if not data:
            return b"\x00"
        b = bytearray(data)
        for f, x in flips:
            b[min(len(b) - 1, int(f * len(b)))] ^= x
        return bytes(b)

    return _named("flip", fn)


byte_flips = st.lists(st.tuples(fractions, st.integers(1, 255)), min_size=1, max_size=8).map(_flip)
non_utf8 = st.tuples(fractions, st.lists(st.sampled_from([0xFF, 0xFE, 0x80, 0xC3, 0xC0, 0xED]), min_size=1, max_size=4)).map(
    lambda a: _named("non_utf8", lambda data, rng, path: data[: _at(a[0], len(data))] + bytes(a[1]) + data[_at(a[0], len(data)):]))

_BAD_NUMBERS = [b"nan", b"inf", b"-inf", b"1e999", b"NaN", b"Infinity", b".nan", b".inf", b"-0", b"1e-400"]


def _number(args):
    f, bad = args

    def fn(data, rng, path):
        nums = list(fi._NUMBER.finditer(data))
        if not nums:
            return data + b" " + bad
        m = nums[min(len(nums) - 1, int(f * len(nums)))]
        return data[: m.start()] + bad + data[m.end():]

    return _named("nan", fn)


bad_number = st.tuples(fractions, st.sampled_from(_BAD_NUMBERS)).map(_number)


def _seeded(name: str, inner: Mutation):
    return st.integers(0, 2**32 - 1).map(lambda s: _named(name, lambda data, rng, path: inner(data, np.random.default_rng(s), path)))


json_type = _seeded("json_type", fi._mut_json_type)
jsonl_line = _seeded("jsonl_line", fi._mut_jsonl_line)
npz_arrays = _seeded("npz_arrays", fi._mut_npz_arrays)


def _image(args):
    shape, dtype, fill = args

    def fn(data, rng, path):
        img = np.full(shape, fill, dtype=np.float64).astype(dtype)
        ok, buf = cv2.imencode(".tiff" if dtype == np.float32 else ".png", img)
        return buf.tobytes() if ok else b""

    return _named("image", fn)


wrong_image = st.tuples(st.sampled_from([(1, 1), (fi.H, fi.W, 3), (fi.H, fi.W), (fi.H + 2, fi.W), (fi.H, fi.W, 4), (fi.H, fi.W + 1, 3)]),
                        st.sampled_from([np.uint8, np.uint16, np.float32]), st.integers(0, 65535)).map(_image)

path_damage = st.sampled_from(fi.PATH_MUTATIONS)

damages = st.one_of(empty, truncation, random_bytes, byte_flips, non_utf8, bad_number, json_type, jsonl_line, npz_arrays,
                    wrong_image, path_damage)
"""One damage: a byte mutation ``fn(data, rng, path) -> bytes`` or a path damage's name."""

files = st.sampled_from([(t, f) for t in TARGETS for f in t.files])
"""A (reader, file of its valid input) pair."""


def fuzz_cases() -> st.SearchStrategy[tuple[Target, str, object]]:
    """(target, file, damage) cases over every reader and file."""
    return st.tuples(files, damages).map(lambda c: (c[0][0], c[0][1], c[1]))
