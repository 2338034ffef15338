"""Ray-cast rendering of a synthetic scene: colour, exact depth, class/instance masks, GT boxes.

One open3d RaycastingScene holds all static geometry and is reused for every frame. A moving
model (the obstacle, a pushed object) lives in its own scene in its object frame: the camera rays inside its projected 3D box
are moved into that frame (a rigid transform keeps the ray parameter t, hence depth) and the
nearer hit wins.

Rays are cast through pixel centres with camera-frame directions ((u - cx) / fx, (v - cy) / fy, 1),
so the hit parameter t *is* the depth along the optical axis.

Visibility of an object = its visible pixels / the pixels it would cover unoccluded in the same
view. The unoccluded count tests rays against a scene that holds that object alone, and only
where the answer is not already known: inside the convex hull of the object's projected 3D box,
at pixels that do not show the object but show something nearer than the object's farthest box
corner (elsewhere the object cannot be hidden). Exact, and cheap.

Speed (issue 2: >= 20 frames/s at 640x480 on 2 cores): beyond the ray cast, the per-pixel work
runs over row strips of ~32k pixels, so its temporaries stay in the L2 cache, on a small thread
pool (numpy and cv2 release the GIL); per-triangle tables are read with ``np.take`` (several times
faster than fancy indexing); the shading strips run while the main thread computes the boxes.
Strips are independent, so the output does not depend on the number of threads.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d
import open3d.core as o3c

from surfels.camera import Intrinsics, pixel_grid
from objectfusion.synthetic.scene import MeshSoup, SceneLayout, SceneObject
from objectfusion.synthetic.texture import ProceduralTexture

_INVALID = np.uint32(o3d.t.geometry.RaycastingScene.INVALID_ID)
# pixels per row strip of the per-pixel work: its temporaries stay in the CPU's L2 cache
_STRIP_PIXELS = 1 << 15


@dataclass
class RenderedView:
    """One noise-free rendering (HxW arrays).

    color: HxWx3 uint8 RGB. depth: float32 metres along the optical axis (0 = no surface).
    cos_incidence: float32 |cos| of the angle between viewing ray and surface normal.
    class_mask: uint8 class_id + 1 (0 = background). instance_mask: uint16 (0 = none).
    boxes: list of box dicts (see ``SceneRenderer.boxes``).
    """

    color: np.ndarray
    depth: np.ndarray
    cos_incidence: np.ndarray
    class_mask: np.ndarray
    instance_mask: np.ndarray
    boxes: list[dict]


def _raycasting_scene(soup: MeshSoup) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3c.Tensor(soup.vertices), o3c.Tensor(soup.triangles))
    return scene


def _transform_rays(rays: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Rays (..., 6) float32 moved by the rigid transform T (4x4)."""
    R = T[:3, :3].astype(np.float32)
    out = np.empty_like(rays)
    out[..., :3] = rays[..., :3] @ R.T + T[:3, 3].astype(np.float32)
    out[..., 3:] = rays[..., 3:] @ R.T
    return out


def _face_normals(soup: MeshSoup) -> np.ndarray:
    v = soup.vertices.astype(np.float64)
    a, b, c = (v[soup.triangles[:, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)


@dataclass
class _TriangleTables:
    """Per-triangle attributes of a MeshSoup plus a last 'no hit' row (all zero)."""

    keys: np.ndarray  # int32 texture keys
    light: np.ndarray  # float32 shading x 255
    instance: np.ndarray  # uint16
    class_label: np.ndarray  # uint8
    normals: np.ndarray  # (M, 3) face normals in the soup's frame
    first_vertex: np.ndarray  # (M, 3) one vertex of each triangle, same frame

    @classmethod
    def build(cls, soup: MeshSoup) -> "_TriangleTables":
        n = _face_normals(soup)
        z = lambda a: np.concatenate([a, np.zeros((1,) + a.shape[1:], a.dtype)])
        keys = z(ProceduralTexture.triangle_keys(soup.material, n))
        if keys.max(initial=0) >= 1 << 16:
            raise ValueError(f"scene has {keys.max() // 3 + 1} materials; at most {(1 << 16) // 3} are supported")
        instance = z(soup.instance.astype(np.uint16))
        return cls(
            keys=keys,
            light=z(ProceduralTexture.triangle_light(n)),
            instance=instance,
            class_label=z(soup.class_label.astype(np.uint8)),
            normals=n,
            first_vertex=soup.vertices[soup.triangles[:, 0]].astype(np.float64),
        )

    def plane_offsets(self, camera_center: np.ndarray) -> np.ndarray:
        """|n . (v0 - c)| per triangle (+ a zero 'no hit' row): the distance of the camera centre
        ``c`` to each triangle's plane, float32. For a hit at ray parameter t along a ray d this gives
        |cos(incidence)| = offset / (t |d|) without touching the per-pixel normals."""
        h = np.abs(np.einsum("mk,mk->m", self.normals, self.first_vertex - camera_center))
        return np.append(h, 0.0).astype(np.float32)

    def index(self, prim: np.ndarray) -> np.ndarray:
        """Row of each primitive id (the 'no hit' id maps to the zero row). Read tables with
        ``np.take(table, row)``: several times faster than ``table[row]`` fancy indexing."""
        return np.minimum(prim, np.uint32(len(self.keys) - 1))


class SceneRenderer:
    """Renders views of a SceneLayout with a procedural texture (see module docstring)."""

    def __init__(self, layout: SceneLayout, intrinsics: Intrinsics, texture: ProceduralTexture, threads: int = 0):
        self.layout = layout
        self.intrinsics = intrinsics
        self.texture = texture
        self.threads = int(threads)
        workers = self.threads if self.threads > 0 else (os.cpu_count() or 1)
        # shades image strips in parallel (its threads start on first use)
        self._executor = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="synthetic-shade") if workers > 1 else None
        static = layout.static_soup()
        self._static = _TriangleTables.build(static)
        self._static_scene = _raycasting_scene(static)
        # every moving model (the obstacle, a pushed object) in its own object frame
        self._movers: dict[int, tuple[_TriangleTables, o3d.t.geometry.RaycastingScene]] = {}
        for m in layout.movers:
            soup = layout.object_soup(m.instance_id)
            self._movers[m.instance_id] = (_TriangleTables.build(soup), _raycasting_scene(soup))
        # one scene per labelled object (the obstacle's in its own frame) for unoccluded counts
        self._object_scenes = {o.instance_id: _raycasting_scene(layout.object_soup(o.instance_id)) for o in layout.objects}
        # camera-frame ray directions ((u - cx) / fx, (v - cy) / fy, 1) factor into a per-column x
        # and a per-row y, so each world direction plane is an outer sum (no HxWx3 transform)
        self._xc = ((np.arange(intrinsics.width) - intrinsics.cx) / intrinsics.fx).astype(np.float32)
        self._yc = ((np.arange(intrinsics.height) - intrinsics.cy) / intrinsics.fy).astype(np.float32)
        u, v = pixel_grid(intrinsics)
        self._dirs_c = np.ascontiguousarray(np.stack(
            [(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, np.ones_like(u)], axis=-1
        ).astype(np.float32))
        self._inv_dir_norm = (1.0 / np.linalg.norm(self._dirs_c, axis=-1)).astype(np.float32)
        self._max_instance = max([o.instance_id for o in layout.objects], default=0)
        # build every BVH now (open3d commits a scene lazily on its first query), so that
        # frames rendered on several threads only ever read the scenes
        probe = o3c.Tensor(np.array([[0, 0, 0, 0, 0, 1]], np.float32))
        for scene in [self._static_scene, *(sc for _, sc in self._movers.values()), *self._object_scenes.values()]:
            if scene is not None:
                scene.cast_rays(probe)
                scene.test_occlusions(probe)
        self._class_of_instance = np.zeros(self._max_instance + 1, np.uint8)  # instance id -> class_id + 1
        for o in layout.objects:
            self._class_of_instance[o.instance_id] = o.class_id + 1

    def _map(self):
        """``map`` over image strips: an executor's on several cores (numpy and cv2 release the GIL),
        the builtin one when ``threads`` is 1."""
        return map if self._executor is None else self._executor.map

    def rays(self, T_wc: np.ndarray) -> np.ndarray:
        """HxWx6 float32 world rays (origin, direction with camera-frame z = 1) of camera T_wc."""
        return self._rays_and_directions(T_wc)[0]

    def _rays_and_directions(self, T_wc: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """(HxWx6 rays, [dx, dy, dz] world direction planes); planes keep later per-pixel math contiguous."""
        H, W = self.intrinsics.height, self.intrinsics.width
        R = T_wc[:3, :3].astype(np.float32)
        # world direction plane k = R[k, 0] x_c(column) + R[k, 1] y_c(row) + R[k, 2]
        dirs = [np.add((R[k, 0] * self._xc)[None, :], (R[k, 1] * self._yc + R[k, 2])[:, None]) for k in range(3)]
        rays = np.empty((H, W, 6), np.float32)
        rows = max(1, _STRIP_PIXELS // W)
        origin = [np.full((rows, W), np.float32(c), np.float32) for c in T_wc[:3, 3]]

        def strip(r0: int) -> None:
            s = slice(r0, r0 + rows)
            n = len(range(H)[s])
            cv2.merge([o[:n] for o in origin] + [d[s] for d in dirs], rays[s])

        for _ in self._map()(strip, range(0, H, rows)):
            pass
        return rays, dirs

    def _cast(self, scene, rays: np.ndarray):
        """(t_hit, primitive ids, primitive normals) of rays (..., 6) float32 against ``scene``."""
        out = scene.cast_rays(o3c.Tensor.from_numpy(np.ascontiguousarray(rays)), nthreads=self.threads)
        return out["t_hit"].numpy(), out["primitive_ids"].numpy(), out["primitive_normals"].numpy()

    def _box_rects(self, objects: list[SceneObject], T_cw: np.ndarray) -> list[tuple[int, int, int, int, float, np.ndarray | None]]:
        """Per object: pixel rectangle (x0, y0, x1, y1; end exclusive) holding its projected 3D box,
        the box's farthest depth (metres) and its 8 projected corners ((8, 2) pixels; None when the
        box reaches behind the camera: then the rectangle is the whole image). All objects in one
        vectorised projection."""
        H, W = self.intrinsics.height, self.intrinsics.width
        K = self.intrinsics
        if not objects:
            return []
        pc = np.stack([o.corners() for o in objects]) @ T_cw[:3, :3].T + T_cw[:3, 3]  # (n, 8, 3)
        z = pc[..., 2]
        zmax = z.max(axis=1)
        behind = (z < 1e-3).any(axis=1)
        zs = np.where(z < 1e-3, 1.0, z)
        u = K.fx * pc[..., 0] / zs + K.cx
        v = K.fy * pc[..., 1] / zs + K.cy
        x0 = np.clip(np.floor(u.min(axis=1)) - 1, 0, W).astype(int)
        x1 = np.clip(np.ceil(u.max(axis=1)) + 2, 0, W).astype(int)
        y0 = np.clip(np.floor(v.min(axis=1)) - 1, 0, H).astype(int)
        y1 = np.clip(np.ceil(v.max(axis=1)) + 2, 0, H).astype(int)
        uv = np.stack([u, v], axis=-1)
        # a box reaching behind the camera can project anywhere: the whole image
        return [(0, 0, W, H, float(zmax[i]), None) if behind[i]
                else (int(x0[i]), int(y0[i]), int(x1[i]), int(y1[i]), float(zmax[i]), uv[i])
                for i in range(len(objects))]

    @staticmethod
    def _hull_mask(corners_px: np.ndarray, x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
        """(y1 - y0, x1 - x0) bool: pixels whose centre may lie in the convex hull of the projected
        box corners (the hull, rasterised at 1/16 pixel and grown by one pixel to be conservative).
        Every pixel of the object lies in it."""
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        local = np.clip(corners_px - (x0, y0), -1e6, 1e6)
        hull = cv2.convexHull(np.round(local * 16).astype(np.int32))
        cv2.fillConvexPoly(mask, hull, 1, cv2.LINE_8, shift=4)
        return cv2.dilate(mask, np.ones((3, 3), np.uint8)).view(bool)

    def _mover_poses(self, poses) -> dict[int, np.ndarray]:
        """{instance_id: T_wo} of every mover; a bare 4x4 array is the obstacle's pose (the older call)."""
        if poses is None:
            poses = {}
        elif not isinstance(poses, dict):
            if self.layout.obstacle is None:
                raise ValueError("render(): got an obstacle pose but this scene has no obstacle")
            poses = {self.layout.obstacle.instance_id: np.asarray(poses)}
        missing = sorted(set(self._movers) - set(poses))
        if missing:
            raise ValueError(f"this scene has moving objects {missing}: render() needs their poses T_wo")
        return poses

    def render(self, T_wc: np.ndarray, objects: list[SceneObject], mover_poses=None) -> RenderedView:
        """Noise-free view from camera ``T_wc``; ``objects`` are the records at this frame (for the
        projected 3D boxes); ``mover_poses``: {instance_id: 4x4 T_wo} of the moving objects (required
        when the scene has any; a bare 4x4 array is the obstacle's pose)."""
        mover_poses = self._mover_poses(mover_poses)
        rays, dirs = self._rays_and_directions(T_wc)
        t, prim, _ = self._cast(self._static_scene, rays)
        st = self._static
        H, W = prim.shape
        hit = np.empty((H, W), bool)
        keys = np.empty((H, W), np.int32)
        instance = np.empty((H, W), np.uint16)
        light = np.empty((H, W), np.float32)
        depth = np.empty((H, W), np.float32)
        points = [np.empty((H, W), np.float32) for _ in range(3)]
        cos_inc = np.empty((H, W), np.float32)
        offsets = st.plane_offsets(T_wc[:3, 3])
        origin = [np.float32(c) for c in T_wc[:3, 3]]
        rows = max(1, _STRIP_PIXELS // W)

        def strip(r0: int) -> None:
            # per-pixel attributes of the hit triangles, one L2-sized row strip at a time
            s = slice(r0, r0 + rows)
            p = prim[s]
            row = st.index(p)
            h = np.not_equal(p, _INVALID, out=hit[s])
            np.take(st.keys, row, out=keys[s])
            np.take(st.instance, row, out=instance[s])
            np.take(st.light, row, out=light[s])
            d = np.multiply(t[s], h, out=depth[s])  # misses (t = inf) get depth 0
            np.copyto(d, np.float32(0.0), where=~h)
            for k in range(3):  # world hit points o + t d, as three contiguous planes
                q = np.multiply(d, dirs[k][s], out=points[k][s])
                q += origin[k]
            # |cos incidence| = (camera-plane distance) / (t |d|), 0 where nothing is hit
            c = np.take(offsets, row, out=cos_inc[s])
            with np.errstate(divide="ignore", invalid="ignore"):
                c *= self._inv_dir_norm[s]
                c /= d
            np.minimum(c, np.float32(1.0), out=c)
            np.copyto(c, np.float32(0.0), where=~h)

        for _ in self._map()(strip, range(0, H, rows)):
            pass
        t = depth
        T_cw = np.linalg.inv(T_wc)
        for obj in objects:
            if obj.instance_id not in self._movers:
                continue
            ob, scene = self._movers[obj.instance_id]
            T_wo = mover_poses[obj.instance_id]
            x0, y0, x1, y1, _, _ = self._box_rects([obj], T_cw)[0]
            if x1 > x0 and y1 > y0:
                local = _transform_rays(rays[y0:y1, x0:x1], np.linalg.inv(T_wo))
                t2, prim2, _ = self._cast(scene, local)
                win = (slice(y0, y1), slice(x0, x1))
                near = (prim2 != _INVALID) & ((t2 < t[win]) | ~hit[win])
                if near.any():
                    r2 = ob.index(prim2)
                    R = T_wo[:3, :3]
                    light2 = ProceduralTexture.triangle_light(ob.normals @ R.T)  # lit in the world
                    t[win] = np.where(near, t2, t[win])
                    hit[win] |= near
                    keys[win] = np.where(near, ob.keys[r2], keys[win])
                    light[win] = np.where(near, np.append(light2, 0.0).astype(np.float32)[r2], light[win])
                    instance[win] = np.where(near, ob.instance[r2], instance[win])
                    # a mover's texture is attached to its own frame, so it moves with it
                    local_pts = local[..., :3] + np.where(near, t2, 0)[..., None] * local[..., 3:]
                    for k in range(3):
                        points[k][win] = np.where(near, local_pts[..., k], points[k][win])
                    with np.errstate(divide="ignore", invalid="ignore"):
                        cos2 = ob.plane_offsets(local[0, 0, :3].astype(np.float64))[r2] * self._inv_dir_norm[win] / t2
                    cos_inc[win] = np.where(near, np.minimum(cos2, np.float32(1.0)), cos_inc[win])
        class_mask = np.take(self._class_of_instance, instance)
        # shading strips run on the executor's threads while this thread computes the boxes
        color, shading = self.texture.shade_begin(points, keys, light, self._map())
        boxes = self.boxes(rays, T_cw, t, instance, objects, mover_poses)
        for _ in shading:
            pass
        return RenderedView(color, t, cos_inc, class_mask, instance, boxes)

    def boxes(self, rays: np.ndarray, T_cw: np.ndarray, depth: np.ndarray, instance: np.ndarray, objects: list[SceneObject],
              mover_poses: dict[int, np.ndarray] | None = None) -> list[dict]:
        """GT boxes of the objects with at least one visible pixel.

        Each: x_left, y_top, width, height (pixels: the bounding rectangle of the visible instance
        pixels, width = x_max - x_min + 1), class_name, class_id, instance_id, visibility (visible /
        unoccluded pixels, in (0, 1]), truncated (the unoccluded object touches the image border),
        visible_pixels, unoccluded_pixels.
        """
        H, W = instance.shape
        out = []
        rays_flat = rays.reshape(-1, 6)
        # the projected 3D box holds every pixel of the object (a convex hull of its corners)
        for obj, (x0, y0, x1, y1, zmax, corners_px) in zip(objects, self._box_rects(objects, T_cw)):
            window = instance[y0:y1, x0:x1] == obj.instance_id
            visible = int(np.count_nonzero(window))
            if visible == 0:
                continue
            cols = np.flatnonzero(window.any(axis=0))
            rows = np.flatnonzero(window.any(axis=1))
            # only pixels inside the projected box that show something nearer than the object's
            # far side can hide it
            unknown = ~window & (depth[y0:y1, x0:x1] < zmax)
            if corners_px is not None:
                unknown &= self._hull_mask(corners_px, x0, y0, x1, y1)
            covered = window.copy()
            ys, xs = np.nonzero(unknown)
            if len(ys):
                sub = np.take(rays_flat, (ys + y0) * W + (xs + x0), axis=0)
                if mover_poses and obj.instance_id in mover_poses:  # a mover's scene is in its own frame
                    sub = _transform_rays(sub, np.linalg.inv(mover_poses[obj.instance_id]))
                covered[ys, xs] = self._object_scenes[obj.instance_id].test_occlusions(
                    o3c.Tensor.from_numpy(np.ascontiguousarray(sub)), nthreads=self.threads).numpy()
            unoccluded = int(np.count_nonzero(covered))
            truncated = bool(
                (y0 == 0 and covered[0].any()) or (y1 == H and covered[-1].any())
                or (x0 == 0 and covered[:, 0].any()) or (x1 == W and covered[:, -1].any())
            )
            out.append({
                "x_left": float(x0 + cols[0]),
                "y_top": float(y0 + rows[0]),
                "width": float(cols[-1] - cols[0] + 1),
                "height": float(rows[-1] - rows[0] + 1),
                "class_name": obj.class_name,
                "class_id": int(obj.class_id),
                "instance_id": int(obj.instance_id),
                "visibility": float(visible / unoccluded),
                "truncated": truncated,
                "visible_pixels": visible,
                "unoccluded_pixels": unoccluded,
            })
        return out
