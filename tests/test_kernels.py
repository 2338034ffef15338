"""surfels.kernels: the window minimum against torch's max-pool, and the planes transform."""

import surfels  # noqa: F401
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from surfels.kernels import rigid_planes, window_argmin


@pytest.mark.parametrize("h,w,k", [(24, 32, 1), (24, 32, 2), (7, 5, 2), (1, 9, 1)])
def test_window_argmin_matches_max_pool(h, w, k):
    rng = np.random.default_rng(h * w + k)
    # Distinct values on a 1 mm grid (ties within 10 um would be broken by index, not by value).
    vals = rng.permutation(h * w).astype(np.float32) * 1e-3 + 0.3
    vals[rng.random(h * w) < 0.5] = np.inf
    vals[:w] = np.inf  # an empty first row: windows near it see nothing or only the rows below
    z = torch.from_numpy(vals)
    neg, arg = F.max_pool2d(-z.view(1, 1, h, w), 2 * k + 1, stride=1, padding=k, return_indices=True)
    found_ref = torch.isfinite(neg.view(-1))
    got, found = window_argmin(z, h, w, k)
    assert torch.equal(found, found_ref)
    assert torch.equal(got[found], arg.view(-1)[found_ref])


def test_window_argmin_hand_example():
    inf = float("inf")
    z = torch.tensor([[inf, 2.0, inf], [inf, inf, inf], [inf, inf, 1.0]]).view(-1)
    arg, found = window_argmin(z, 3, 3, 1)
    # Centre pixel (1, 1) sees both values: the 1.0 at flat index 8 wins; corner (0, 0) sees only
    # the 2.0 at index 1; corner (2, 0) sees neither.
    assert found.tolist() == [True] * 6 + [False, True, True]
    assert arg[4] == 8 and arg[0] == 1 and arg[2] == 1 and arg[5] == 8 and arg[7] == 8


def test_rigid_planes_is_R_p_plus_t():
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = torch.tensor(q, dtype=torch.float32)
    t = torch.tensor([0.1, -2.0, 3.0])
    p = torch.tensor(rng.normal(size=(50, 3)), dtype=torch.float32)
    out = rigid_planes(R, t, p)
    assert out.shape == (3, 50)
    assert torch.allclose(out.T, p @ R.T + t, atol=1e-6)
