"""The checkpoint state codec: arrays go to the npz, the rest is plain JSON; nothing is pickled."""

from __future__ import annotations

import json

import numpy as np
import pytest

from objectfusion.run.checkpoint import CheckpointError, join_arrays, split_arrays


class _Npz(dict):
    @property
    def files(self):
        return list(self)


def test_split_and_join_round_trip_exactly():
    state = {"poses": np.arange(32, dtype=np.float64).reshape(2, 4, 4), "ok": np.array([True, False]),
             "n": np.int64(3), "x": np.float32(0.5), "nested": [{"a": np.zeros(3, np.int32)}, None, "s", 1e-300],
             "rng": {"state": {"state": 2**100, "inc": 7}}}
    arrays: dict = {}
    tree = split_arrays(state, arrays)
    back = join_arrays(json.loads(json.dumps(tree)), _Npz(arrays), "test")
    np.testing.assert_array_equal(back["poses"], state["poses"])
    assert back["poses"].dtype == np.float64 and back["ok"].dtype == bool
    assert back["n"] == 3 and back["x"] == 0.5 and back["nested"][1:] == [None, "s", 1e-300]
    assert back["rng"]["state"]["state"] == 2**100
    assert set(arrays) == {"s.poses", "s.ok", "s.nested.0.a"}


def test_objects_are_not_stored():
    with pytest.raises(TypeError, match="object arrays"):
        split_arrays({"a": np.array([object()])}, {})
    with pytest.raises(TypeError, match="not storable"):
        split_arrays({"a": object()}, {})


def test_a_missing_array_is_named():
    with pytest.raises(CheckpointError, match="'s.gone'.*missing"):
        join_arrays({"a": {"__array__": "s.gone"}}, _Npz(), "ck/state.npz")
