"""Cellular (Worley) surface texture of the evaluation-only generator.

The project's generator colours surfaces from multi-octave *value noise* (smooth blobs plus
stripes). This one uses *cellular noise*: the distance from each texel to the nearest of a set of
random feature points (Worley 1996), which gives a pattern of cells with sharp ridges (stone,
foam, leather-like), two cell sizes per tile. The per-pixel shading path (tri-planar projection,
two bilinear reads, a palette gather) is the project renderer's, so only the kind of pattern
differs; the colour still depends only on the surface point, never on the view.
"""

from __future__ import annotations

import cv2
import numpy as np

from objectfusion.synthetic.shapes import Material
from objectfusion.synthetic.texture import ProceduralTexture


def tileable_cell_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """size x size float32 tileable cellular noise, histogram-equalised to [0, 1].

    ``cells`` random feature points in the tile; each texel's value is its distance to the
    nearest one, with wrap-around (the tile is laid out 3x3 and the centre copy kept), computed by
    OpenCV's exact Euclidean distance transform.
    """
    mask = np.full((size, size), 255, np.uint8)
    pts = rng.integers(0, size, (cells, 2))
    mask[pts[:, 0], pts[:, 1]] = 0
    big = np.tile(mask, (3, 3))
    dist = cv2.distanceTransform(big, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[size : 2 * size, size : 2 * size]
    ranks = np.empty(dist.size, dtype=np.float32)
    ranks[np.argsort(dist, axis=None, kind="stable")] = np.linspace(0.0, 1.0, dist.size, dtype=np.float32)
    return ranks.reshape(size, size)


class CellTexture(ProceduralTexture):
    """ProceduralTexture whose fine and coarse tiles are cellular noise of two cell densities."""

    def __init__(self, materials: list[Material], rng: np.random.Generator, size: int = 512):
        super().__init__(materials, rng, size)
        fine = tileable_cell_noise(rng, self.size, cells=int(self.size * self.size / 90))  # ~10-texel cells
        coarse = tileable_cell_noise(rng, self.size, cells=int(self.size * self.size / 2500))  # ~50-texel cells
        # a little of the coarse cells in the fine tile breaks the regular look of equal-size cells
        self.fine = (0.8 * fine + 0.2 * coarse).astype(np.float32)
        self.coarse = coarse
        self._fine_padded = np.pad(self.fine, ((0, 1), (0, 1)), mode="wrap")
        self._coarse_padded = np.pad(self.coarse, ((0, 1), (0, 1)), mode="wrap")
