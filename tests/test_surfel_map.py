"""SurfelMap: struct-of-arrays storage, geometric growth, extra channels kept aligned with surfels."""

import pytest
import torch

from surfels.map import SurfelMap


def _append(m: SurfelMap, n: int, frame: int = 0, start: float = 0.0, **channels):
    pos = torch.arange(start, start + n, dtype=torch.float32)[:, None].repeat(1, 3)
    nrm = torch.tensor([[0.0, 0.0, -1.0]]).repeat(n, 1)
    return m.append(pos, nrm, torch.full((n, 3), 0.5), torch.full((n,), 0.01), torch.ones(n), frame, **channels)


def test_append_grows_geometrically_and_keeps_values():
    m = SurfelMap(capacity=4, growth_factor=2.0)
    caps = []
    for i in range(10):
        _append(m, 3, frame=i, start=3 * i)
        caps.append(m.capacity)
    assert len(m) == 30
    # Each reallocation at least doubles: far fewer distinct capacities than appends.
    assert len(set(caps)) <= 4
    assert torch.equal(m.position[:, 0], torch.arange(30, dtype=torch.float32))
    assert torch.equal(m.t0, torch.arange(10, dtype=torch.int32).repeat_interleave(3))
    assert m.position.shape == (30, 3) and m.radius.shape == (30,)


def test_views_are_live_rows():
    m = SurfelMap(capacity=8)
    _append(m, 5)
    m.confidence[2] = 7.0
    assert m.field("confidence")[2].item() == 7.0


def test_channels_fill_and_survive_removal_aligned():
    m = SurfelMap(capacity=4)
    _append(m, 6)
    prob = m.add_channel("label_prob", 3, torch.float16, fill=0.25)
    inst = m.add_channel("instance", None, torch.int32, fill=-1)
    assert prob.shape == (6, 3) and inst.shape == (6,)
    assert torch.all(prob == 0.25) and torch.all(inst == -1)
    # Tag every surfel's channels with its own position so alignment is checkable.
    m.channel("instance")[:] = m.position[:, 0].to(torch.int32)
    m.channel("label_prob")[:, 0] = m.position[:, 0].to(torch.float16)
    new = _append(m, 4, start=6.0)  # forces a reallocation (capacity 4 -> ...)
    assert torch.equal(new, torch.arange(6, 10))
    assert torch.all(m.channel("instance")[6:] == -1)
    assert torch.all(m.channel("label_prob")[6:] == 0.25)
    m.channel("instance")[6:] = torch.arange(6, 10, dtype=torch.int32)
    drop = torch.zeros(10, dtype=torch.bool)
    drop[[0, 3, 7]] = True
    gen = m.generation
    remap = m.remove(drop)
    assert m.generation == gen + 1
    assert len(m) == 7
    assert remap.tolist() == [-1, 0, 1, -1, 2, 3, 4, -1, 5, 6]
    assert torch.equal(m.channel("instance"), m.position[:, 0].to(torch.int32))
    assert torch.equal(m.channel("label_prob")[:4, 0].float(), m.position[:4, 0])
    # Rows freed by the removal must not leak old channel values into new surfels.
    _append(m, 3, start=100.0)
    assert torch.all(m.channel("instance")[7:] == -1)


def test_append_with_channel_values_and_errors():
    m = SurfelMap(capacity=2)
    m.add_channel("instance", 1, torch.int32, fill=-1)
    _append(m, 2, instance=torch.tensor([[4], [5]], dtype=torch.int32))
    assert m.channel("instance").shape == (2, 1)
    assert m.channel("instance")[:, 0].tolist() == [4, 5]
    with pytest.raises(KeyError, match="unknown channel"):
        _append(m, 1, nosuch=torch.zeros(1))
    with pytest.raises(ValueError, match="exists"):
        m.add_channel("instance", 2, torch.int32)
    with pytest.raises(ValueError, match="core field"):
        m.add_channel("position", 3, torch.float32)
    with pytest.raises(KeyError):
        m.channel("nosuch")
    assert m.add_channel("instance", 1, torch.int32, fill=-1).shape == (2, 1)  # same spec: no-op


def test_active_and_stable_masks():
    m = SurfelMap(capacity=8)
    _append(m, 3, frame=0)
    _append(m, 3, frame=250)
    m.confidence[:] = torch.tensor([1.0, 12.0, 10.0, 0.0, 9.99, 30.0])
    assert m.active_mask(300, 200).tolist() == [False] * 3 + [True] * 3
    assert m.stable_mask(10.0).tolist() == [False, True, True, False, False, True]


def test_bytes_per_surfel():
    m = SurfelMap(capacity=2)
    assert m.nbytes_per_surfel() == 52
    m.add_channel("label_prob", 81, torch.float16)
    assert m.nbytes_per_surfel() == 52 + 162


def test_cuda_request_without_cuda_is_a_clear_error():
    if torch.cuda.is_available():
        m = SurfelMap(capacity=4, device="cuda")
        _append(m, 2)
        assert m.position.is_cuda
    else:
        with pytest.raises(RuntimeError, match="CUDA is not available"):
            SurfelMap(capacity=4, device="cuda")


def test_keep_with_an_untouched_prefix_compacts_only_the_tail():
    m = SurfelMap(capacity=16)
    _append(m, 12)
    x = m.position[:, 0].clone()
    keep = torch.ones(12, dtype=torch.bool)
    keep[[5, 6, 10]] = False  # first removal in the middle: rows 0..4 stay put
    remap = m.keep(keep)
    assert len(m) == 9
    assert remap.tolist() == [0, 1, 2, 3, 4, -1, -1, 5, 6, 7, -1, 8]
    assert torch.equal(m.position[:, 0], x[keep])
    assert torch.equal(m.keep(torch.ones(9, dtype=torch.bool)), torch.arange(9))  # nothing removed
    assert torch.equal(m.position[:, 0], x[keep])
