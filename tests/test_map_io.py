"""Map file format: bit-exact round trip with channels, version / format checks naming the file, atomic writes."""

import json
import os

import numpy as np
import pytest
import torch

from surfels.map import SurfelMap
from surfels.map_io import FORMAT_VERSION, MapFormatError, load_map, read_header, save_map


def _random_map(n=257, seed=0):
    g = torch.Generator().manual_seed(seed)
    m = SurfelMap(capacity=16)
    nrm = torch.randn(n, 3, generator=g)
    m.append(
        torch.randn(n, 3, generator=g),
        nrm / nrm.norm(dim=1, keepdim=True),
        torch.rand(n, 3, generator=g),
        torch.rand(n, generator=g) * 0.01,
        torch.rand(n, generator=g) * 20,
        torch.randint(0, 100, (n,), generator=g, dtype=torch.int32),
        torch.randint(100, 200, (n,), generator=g, dtype=torch.int32),
    )
    m.add_channel("label_prob", 5, torch.float16, fill=0.2)
    m.channel("label_prob")[:] = torch.rand(n, 5, generator=g).to(torch.float16)
    m.add_channel("instance", None, torch.int32, fill=-1)
    m.channel("instance")[:] = torch.randint(-1, 9, (n,), generator=g, dtype=torch.int32)
    m.add_channel("seen", 1, torch.bool, fill=False)
    m.channel("seen")[::3] = True
    return m


def test_round_trip_bit_exact(tmp_path):
    m = _random_map()
    path = save_map(m, tmp_path / "map.surfels", metadata={"frames": 12})
    back = load_map(path)
    assert len(back) == len(m)
    for name in ("position", "normal", "color", "radius", "confidence", "t0", "t"):
        a, b = m.field(name), back.field(name)
        assert a.dtype == b.dtype and torch.equal(a, b), name
    assert back.channel_names == ["label_prob", "instance", "seen"]
    for name in back.channel_names:
        assert m.channel_spec(name) == back.channel_spec(name)
        assert torch.equal(m.channel(name), back.channel(name)), name
    hdr = read_header(path)
    assert hdr["version"] == FORMAT_VERSION and hdr["count"] == len(m) and hdr["metadata"] == {"frames": 12}
    # The documented size: 52 bytes per surfel of core fields, and the file is close to that.
    per = 52 + 5 * 2 + 4 + 1
    assert m.nbytes_per_surfel() == per
    assert per * len(m) < os.path.getsize(path) < per * len(m) + 8000


def test_empty_map_round_trip(tmp_path):
    m = SurfelMap(capacity=4)
    back = load_map(save_map(m, tmp_path / "empty.surfels"))
    assert len(back) == 0


def test_overwrite_is_atomic_and_leaves_no_temp_files(tmp_path):
    path = tmp_path / "m.surfels"
    save_map(_random_map(10), path)
    save_map(_random_map(20, seed=1), path)
    assert len(load_map(path)) == 20
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.surfels"]


def _rewrite_header(src, dst, **changes):
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    hdr = json.loads(str(arrays["header"]))
    hdr.update(changes)
    arrays["header"] = np.array(json.dumps(hdr))
    with open(dst, "wb") as f:
        np.savez(f, **arrays)


def test_bad_version_and_format_name_the_file(tmp_path):
    good = save_map(_random_map(5), tmp_path / "good.surfels")
    bad = tmp_path / "future.surfels"
    _rewrite_header(good, bad, version=FORMAT_VERSION + 1)
    with pytest.raises(MapFormatError, match=r"future\.surfels.*version"):
        load_map(bad)
    other = tmp_path / "other.surfels"
    _rewrite_header(good, other, format="pointcloud")
    with pytest.raises(MapFormatError, match=r"other\.surfels.*format"):
        load_map(other)
    junk = tmp_path / "junk.surfels"
    junk.write_bytes(b"not a zip")
    with pytest.raises(MapFormatError, match=r"junk\.surfels"):
        load_map(junk)
    with pytest.raises(FileNotFoundError, match=r"missing\.surfels"):
        load_map(tmp_path / "missing.surfels")


def test_truncated_field_is_reported(tmp_path):
    good = save_map(_random_map(5), tmp_path / "good.surfels")
    with np.load(good) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["radius"] = arrays["radius"][:3]
    bad = tmp_path / "cut.surfels"
    with open(bad, "wb") as f:
        np.savez(f, **arrays)
    with pytest.raises(MapFormatError, match=r"cut\.surfels.*radius"):
        load_map(bad)
