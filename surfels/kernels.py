"""Small per-frame building blocks that torch runs slowly on a CPU, done the fast way.

- :func:`window_argmin`: the minimum of every (2k+1)^2 pixel window and where it is. torch's
  ``max_pool2d(..., return_indices=True)`` takes 5-8 ms for a 5x5 window on a 320x240 image on
  one CPU core here; OpenCV's erosion of packed (depth, pixel) keys gives the same answer in
  about 1 ms. CUDA tensors keep the torch path.
- :func:`rigid_planes`: R x + t for N points as 3 x N planes. One (3x3) @ (3xN) product is 3x
  faster here than the (N x 3) @ (3 x 3) product, and the planes are what per-component
  arithmetic wants anyway.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as F

# Depth quantum of the packed keys: 10 micrometres (the renderer's z-buffer uses the same).
_UNITS_PER_M = 1.0e5
# float64 represents integers exactly up to 2^53: keys are (quantised value << bits) | pixel.
_EXACT_BITS = 53

_kernels: dict[int, np.ndarray] = {}


def _window_kernel(k: int) -> np.ndarray:
    if k not in _kernels:
        _kernels[k] = np.ones((2 * k + 1, 2 * k + 1), np.uint8)
    return _kernels[k]


def window_argmin(values: torch.Tensor, height: int, width: int, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per pixel of an HxW image given flat (H*W,) float ``values`` (metres; +inf = empty, all
    finite values >= 0): the flat index of the smallest value in its (2k+1)^2 window (clipped at
    the image border) and whether the window holds any finite value. Returns (arg (H*W,) int64,
    found (H*W,) bool); arg is meaningless where not found.

    Ties (and values within 10 um of each other) go to the smaller flat index, as torch's
    max-pool (row-major window scan) does. Finite values must stay below about 2^(53 - bits) *
    1e-5 m, bits = the bit length of H*W - 1 (1.7e5 m at 640x480).
    """
    n = height * width
    if values.device.type != "cpu":
        neg, arg = F.max_pool2d(-values.view(1, 1, height, width), 2 * k + 1, stride=1, padding=k, return_indices=True)
        return arg.view(-1), torch.isfinite(neg.view(-1))
    bits = max(1, (n - 1).bit_length())
    q_empty = float((1 << (_EXACT_BITS - bits)) - 1)
    z = values.detach().numpy()
    # Quantised value (inf -> q_empty) shifted above the pixel index: the window minimum of the
    # packed key is the frontmost value, and its low bits say where it is.
    q = np.minimum(z * _UNITS_PER_M, q_empty).astype(np.int64)
    key = (np.left_shift(q, bits) | np.arange(n, dtype=np.int64)).astype(np.float64)
    m = cv2.erode(key.reshape(height, width), _window_kernel(k), borderType=cv2.BORDER_CONSTANT,
                  borderValue=float(1 << _EXACT_BITS)).reshape(-1).astype(np.int64)
    arg = m & ((1 << bits) - 1)
    found = np.right_shift(m, bits) < int(q_empty)
    return torch.from_numpy(arg), torch.from_numpy(found)


def rigid_planes(R: torch.Tensor, t: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """3 x N planes (x, y, z rows) of R p + t for (N, 3) ``points`` (R 3x3, t (3,), float32)."""
    return torch.addmm(t[:, None], R, points.T)
