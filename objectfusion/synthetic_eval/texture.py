"""Cellular (Worley) surface texture of the evaluation-only generator.

The project's generator colours surfaces from multi-octave *value noise* (smooth blobs plus
stripes). This one uses *cellular noise*: the distance from each texel to the nearest of a set of
random feature points (Worley 1996), which gives a pattern of cells with sharp ridges (stone,
foam, leather-like), two cell sizes per tile. The per-pixel shading path (tri-planar projection,
two bilinear reads, a palette gather) is the project renderer's, so only the kind of pattern
differs; the colour still depends only on the surface point, never on the view.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from objectfusion.synthetic.shapes import Material
from objectfusion.synthetic.texture import ProceduralTexture


def tileable_cell_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """size x size float32 tileable cellular noise, histogram-equalised to [0, 1].

    ``cells`` random feature points in the tile; each texel's value is its Euclidean distance (in
    texels) to the nearest one with wrap-around, from a periodic k-d tree (scipy's ``boxsize``).
    The same seed gives the same tile on any machine and thread count. (OpenCV's precise distance
    transform gave a different tile under ``cv2.setNumThreads(1)`` than with several threads,
    so a scene's colours depended on what had set OpenCV's thread count before it was built.)
    """
    pts = rng.integers(0, size, (cells, 2))
    tree = cKDTree(pts.astype(np.float64), boxsize=float(size))
    rows, cols = np.mgrid[0:size, 0:size]
    dist, _ = tree.query(np.stack([rows.ravel(), cols.ravel()], axis=1).astype(np.float64), k=1, workers=1)
    dist = dist.astype(np.float32)
    ranks = np.empty(dist.size, dtype=np.float32)
    ranks[np.argsort(dist, kind="stable")] = np.linspace(0.0, 1.0, dist.size, dtype=np.float32)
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
