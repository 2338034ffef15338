"""Procedural surface texture, evaluated per pixel from the 3D hit point (vectorised).

Tracking needs texture that is rich and does not repeat. Each surface point is coloured from
two tileable multi-octave value-noise images (a fine one and a coarse one, read at
incommensurate scales so their product does not repeat inside a room) plus optional stripes
(wood grain, planks, keys). The image coordinates come from a tri-planar projection of the hit
point: the two world (or object) axes orthogonal to the dominant axis of the surface normal
(normal along x -> (y, z); along y -> (x, z); along z -> (x, y)). The
colour depends only on the surface point, never on the view, so a point looks the same from
every camera (brightness constancy holds exactly for the noise-free colour).
"""

from __future__ import annotations

import cv2
import numpy as np

from objectfusion.synthetic.shapes import Material

# texels per metre of the coarse noise; chosen incommensurate with the fine scales
_COARSE_SCALE = 23.7

# pixels shaded per block (see ``ProceduralTexture.shade``)
_BLOCK_PIXELS = 1 << 15

# two directional lights plus ambient; fixed in the world so shading does not follow the camera
_LIGHTS = np.array([[0.35, -0.55, 0.76], [-0.6, 0.3, 0.5]], dtype=np.float32)
_LIGHTS /= np.linalg.norm(_LIGHTS, axis=1, keepdims=True)
_LIGHT_GAIN = np.array([0.5, 0.2], dtype=np.float32)
_AMBIENT = np.float32(0.38)


def tileable_value_noise(rng: np.random.Generator, size: int, octaves: tuple[int, ...] = (4, 8, 16, 32, 64, 128),
                         persistence: float = 0.7) -> np.ndarray:
    """size x size float32 multi-octave value noise, tileable, histogram-equalised to [0, 1].

    Each octave is a random grid of ``cells`` x ``cells`` values upsampled bicubically with
    wrap-around padding (so the tile joins seamlessly); amplitudes fall by ``persistence`` per
    octave (a high value keeps the fine detail that tracking needs).
    """
    total = np.zeros((size, size), dtype=np.float32)
    amplitude = 1.0
    for cells in octaves:
        grid = rng.random((cells, cells), dtype=np.float32)
        pad = 2
        padded = np.pad(grid, pad, mode="wrap")
        cell_px = size / cells
        big = cv2.resize(padded, (int(round((cells + 2 * pad) * cell_px)),) * 2, interpolation=cv2.INTER_CUBIC)
        start = int(round(pad * cell_px))
        total += amplitude * big[start : start + size, start : start + size]
        amplitude *= persistence
    # equalise: uniform values give the strongest, evenly spread contrast
    ranks = np.empty(total.size, dtype=np.float32)
    ranks[np.argsort(total, axis=None, kind="stable")] = np.linspace(0.0, 1.0, total.size, dtype=np.float32)
    return ranks.reshape(size, size)


class ProceduralTexture:
    """Colours surface points of a scene whose materials are known.

    Per-pixel work is reduced to one gather from a small table keyed by (material, projection
    axis), two bilinear texture reads (cv2.remap with wrap-around) and a few multiply-adds.
    Lighting is per triangle (flat normals), precomputed by ``triangle_light``.
    """

    # columns of the key table
    _S, _OU, _OV, _CU, _CV, _F, _W, _A, _B = 0, 1, 2, 3, 4, 5, 6, 7, 10

    def __init__(self, materials: list[Material], rng: np.random.Generator, size: int = 512):
        self.size = int(size)
        self.fine = tileable_value_noise(rng, self.size)
        self.coarse = tileable_value_noise(rng, self.size, octaves=(2, 4, 8, 16))
        # the tiles plus one wrapped row and column, for bilinear reads at wrapped coordinates
        self._fine_padded = np.pad(self.fine, ((0, 1), (0, 1)), mode="wrap")
        self._coarse_padded = np.pad(self.coarse, ((0, 1), (0, 1)), mode="wrap")
        rows = []
        for m in materials:
            ou, ov, cu, cv = rng.uniform(0, self.size, 4)
            a = np.asarray(m.color_a, dtype=np.float64)
            b = np.asarray(m.color_b, dtype=np.float64) - a
            for axis in range(3):
                # distinct offsets per axis so adjacent faces of a box do not share a pattern
                shift = 131.0 * axis
                rows.append([m.texel_scale, ou + shift, ov, cu, cv + shift, 2 * np.pi * m.stripe_freq, m.stripe_weight, *a, *b])
        self.table = np.asarray(rows, dtype=np.float32).reshape(-1, 13)
        self._table_t = np.ascontiguousarray(self.table.T)
        # 256-entry lookup tables, one per column, for cv2.LUT
        padded = np.zeros((256, 13), np.float32)
        padded[: min(256, len(self.table))] = self.table[:256]
        self._lut = [np.ascontiguousarray(padded[:, c]) for c in range(13)]
        self._lut_axis = (np.arange(256) % 3).astype(np.uint8)
        # (keys * 256, 3) colours for every key and 8-bit mix level
        levels = np.linspace(0.0, 1.0, 256, dtype=np.float32)
        a, b = self.table[:, self._A : self._A + 3], self.table[:, self._B : self._B + 3]
        self._palette = (a[:, None, :] + levels[None, :, None] * b[:, None, :]).reshape(-1, 3).astype(np.float32)

    def _sample(self, padded: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Bilinear reads of a tileable texture at texel coordinates (u, v) (any range; modified in
        place). The coordinates are wrapped into [0, size) first and read from the tile padded by
        one wrapped row and column: cv2.remap is ~9x slower on coordinates outside the image
        (its per-pixel border path) than inside."""
        period = np.float32(self.size)
        inv = np.float32(1.0 / self.size)
        for c in (u, v):
            q = c * inv
            np.floor(q, out=q)
            q *= -period
            c += q
        return cv2.remap(padded, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def _columns(self, keys: np.ndarray):
        """(reader of per-pixel key-table columns, per-pixel projection axis). Uses cv2.LUT when
        the keys fit in 8 bits (much faster than a numpy gather), else a numpy gather."""
        if len(self.table) <= 256:
            k8 = keys.astype(np.uint8)
            return (lambda c: cv2.LUT(k8, self._lut[c])), cv2.LUT(k8, self._lut_axis)
        return (lambda c: np.take(self._table_t[c], keys)), keys % 3

    @staticmethod
    def triangle_keys(material_ids: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """Key (material * 3 + dominant normal axis) of each triangle, int32; normals in the texture's frame."""
        return (material_ids.astype(np.int32) * 3 + np.argmax(np.abs(normals), axis=1)).astype(np.int32)

    @staticmethod
    def triangle_light(world_normals: np.ndarray) -> np.ndarray:
        """Two-sided Lambert shading x 255 per triangle (float32); the normal's sign does not matter."""
        return ((_AMBIENT + np.abs(world_normals.astype(np.float32) @ _LIGHTS.T) @ _LIGHT_GAIN) * np.float32(255.0)).astype(np.float32)

    def shade(self, points: np.ndarray, keys: np.ndarray, light: np.ndarray, map_fn=map) -> np.ndarray:
        """HxWx3 uint8 RGB.

        points: HxWx3 (or a sequence of three HxW planes x, y, z) metres in the frame the texture is attached to (world for static geometry,
        object frame for a moving object); keys: HxW int (``triangle_keys`` of the hit triangle);
        light: HxW float32 (``triangle_light`` of the hit triangle). map_fn: how the row strips are
        processed (builtin ``map``, or an executor's ``map`` to shade strips on several threads;
        the strips are independent, so the result is the same).
        """
        out, pending = self.shade_begin(points, keys, light, map_fn)
        for _ in pending:
            pass
        return out

    def shade_begin(self, points, keys: np.ndarray, light: np.ndarray, map_fn=map):
        """``shade`` in two steps: returns (the HxWx3 uint8 output, an iterator that fills it strip by
        strip). With an executor's ``map`` the strips are already queued on its threads, so the
        caller can do other work before draining the iterator; the output is complete once it is."""
        x, y, z = cv2.split(np.ascontiguousarray(points, dtype=np.float32)) if isinstance(points, np.ndarray) else points
        H, W = keys.shape
        out = np.empty((H, W, 3), np.uint8)
        # row strips of ~32k pixels: the dozen temporaries of a strip stay in the CPU's L2 cache,
        # where a whole-image pass would stream each one through memory (about 3x slower here)
        rows = max(1, _BLOCK_PIXELS // max(W, 1))

        def strip(r0: int) -> None:
            s = slice(r0, r0 + rows)
            out[s] = self._shade_block(x[s], y[s], z[s], keys[s], light[s])

        return out, map_fn(strip, range(0, H, rows))

    def _shade_block(self, x: np.ndarray, y: np.ndarray, z: np.ndarray, keys: np.ndarray, light: np.ndarray) -> np.ndarray:
        """``shade`` of a block of pixels given as contiguous planes."""
        f32 = np.float32
        col, axis = self._columns(keys)
        pu = np.where(axis == 0, y, x)
        pv = np.where(axis == 2, y, z)
        scale = col(self._S)
        fine = self._sample(self._fine_padded, pu * scale + col(self._OU), pv * scale + col(self._OV))
        coarse = self._sample(self._coarse_padded, pu * f32(_COARSE_SCALE) + col(self._CU), pv * f32(_COARSE_SCALE) + col(self._CV))
        # stripes s = sin(2 pi f u + 5 coarse) (wavy grain); in-place arithmetic keeps it cheap:
        # mix = fine + w * ((1 + s) / 2 * (0.4 + 0.6 fine) - fine)
        m = col(self._F) * pu
        m += f32(5.0) * coarse
        np.sin(m, out=m)
        m += f32(1.0)
        m *= f32(0.3) * fine + f32(0.2)
        m -= fine
        m *= col(self._W)
        m += fine
        gain = f32(0.6) * coarse
        gain += f32(0.7)
        gain *= light
        # colour = palette[key, mix quantised to 8 bits] (color_a + mix (color_b - color_a)), one gather
        level = cv2.convertScaleAbs(m, alpha=255.0)
        # (np.take: several times faster than fancy indexing)
        rgb = np.take(self._palette, (keys.astype(np.int32) << 8) | level, axis=0)
        rgb *= gain[..., None]
        return cv2.convertScaleAbs(rgb)  # rounds and saturates to uint8 (all values are >= 0)
