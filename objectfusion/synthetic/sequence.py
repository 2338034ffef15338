"""SyntheticSequence: a lazily rendered RGB-D sequence with full ground truth."""

from __future__ import annotations

import copy
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from typing import Iterator

import numpy as np

from surfels.camera import Intrinsics, RGBDFrame
from objectfusion.synthetic.config import SyntheticConfig
from objectfusion.synthetic.noise import GaussianPool, QuantisedGaussianPool, UniformPool, noisy_color, noisy_depth
from objectfusion.synthetic.presets import DEFAULT_PRESET, PRESETS, Preset
from objectfusion.synthetic.renderer import RenderedView, SceneRenderer
from objectfusion.synthetic.scene import SceneObject, build_layout, object_at_pose
from objectfusion.synthetic.texture import ProceduralTexture
from objectfusion.synthetic.trajectory import camera_path, obstacle_path, walk_through_path

DEFAULT_FRAMES = 300  # 10 s at 30 Hz

# independent random streams per purpose, so changing one part never shifts another
_STREAM_LAYOUT, _STREAM_TEXTURE, _STREAM_CAMERA, _STREAM_OBSTACLE, _STREAM_NOISE = 1, 2, 3, 4, 5


def scaled_intrinsics(cfg: SyntheticConfig, width: int, height: int) -> Intrinsics:
    """Intrinsics of the configured 640x480 camera scaled to ``width`` x ``height``.

    The focal lengths and principal point scale with the width (pixel-centre convention), so a
    320x240 image sees exactly the same field of view.
    """
    c = cfg.camera
    f = width / 640.0
    return Intrinsics(width, height, c.fx * f, c.fy * f, (c.cx + 0.5) * f - 0.5, (c.cy + 0.5) * (height / 480.0) - 0.5)


class SyntheticSequence:
    """A procedural indoor RGB-D sequence with ground truth, rendered on demand.

    ``seq[i]`` returns a ``surfels.camera.RGBDFrame`` (colour RGB uint8, depth float32 metres,
    timestamp i / fps seconds, gt_pose T_wc) whose ``extras`` hold:
      - "class_mask": HxW uint8, class_id + 1 (0 = background)
      - "instance_mask": HxW uint16, instance id (0 = none)
      - "boxes": list of dicts {x_left, y_top, width, height (pixels; the bounding rectangle of the
        instance's visible pixels: width = x_max - x_min + 1), class_name, class_id, instance_id,
        visibility (visible / unoccluded pixels, 0..1], truncated (touches the image border),
        visible_pixels, unoccluded_pixels}
      - "object_poses": {instance_id: 4x4 T_wo} of the moving objects (empty when static)
    ``mover_poses`` holds every moving object's whole path ({instance_id: (frames, 4, 4) T_wo});
    ``obstacle_poses`` the obstacle's alone; ``walk_events`` the times of a 'through' walk.
    Same (preset, frames, seed, noise, size, config) -> bit-identical frames.
    """

    def __init__(self, preset: str | Preset = DEFAULT_PRESET, frames: int | None = 300, seed: int = 0, noise: bool = True,
                 width: int = 640, height: int = 480, config: SyntheticConfig | None = None):
        if isinstance(preset, str):
            if preset not in PRESETS:
                raise ValueError(f"unknown synthetic preset {preset!r}: expected one of {sorted(PRESETS)}")
            preset = PRESETS[preset]
        frames = DEFAULT_FRAMES if frames is None else frames
        if int(frames) < 1:
            raise ValueError(f"frames must be >= 1, got {frames}")
        if int(seed) < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed}")
        if int(width) < 8 or int(height) < 8:
            raise ValueError(f"image size must be at least 8x8, got {width}x{height}")
        self.preset = preset
        self.frames = int(frames)
        self.seed = int(seed)
        self.noise = bool(noise)
        self.config = copy.deepcopy(config) if config is not None else SyntheticConfig()
        self.intrinsics = scaled_intrinsics(self.config, int(width), int(height))
        self.fps = float(self.config.camera.fps)
        self.layout = build_layout(preset, self.config, self._rng(_STREAM_LAYOUT))
        texture = ProceduralTexture(self.layout.materials, self._rng(_STREAM_TEXTURE), self.config.texture_size)
        self.poses = camera_path(preset.trajectory, self.frames, self.fps, self.config.trajectory,
                                 self.layout.cluster_center, self._rng(_STREAM_CAMERA))
        self.obstacle_poses = None
        # {instance_id: (frames, 4, 4) T_wo} of every moving object; their box centres in their own frames
        self.mover_poses: dict[int, np.ndarray] = {}
        self._mover_centers: dict[int, np.ndarray] = {}
        self.walk_events: dict = {}
        if self.layout.obstacle is not None:
            if preset.walk == "through":
                pushed = self.layout.pushed
                T0 = pushed.T_wo if pushed is not None else np.eye(4)
                half = 0.0
                if pushed is not None:
                    lo, hi = pushed.model.bounds()
                    half = float(max(hi[0] - lo[0], hi[1] - lo[1]) / 2.0)
                room = self.config.room
                person, pushed_poses, self.walk_events = walk_through_path(
                    self.frames, self.fps, self.poses, self.layout.cluster_center, T0, half, (room.width / 2, room.depth / 2),
                    self.config.walk_through)
                self.obstacle_poses = person
                if pushed is not None:
                    self.mover_poses[pushed.instance_id] = pushed_poses
            else:
                self.obstacle_poses = obstacle_path(self.frames, self.fps, self.config.obstacle, self.layout.cluster_center,
                                                    self._rng(_STREAM_OBSTACLE))
            self.mover_poses[self.layout.obstacle.instance_id] = self.obstacle_poses
        for m in self.layout.movers:
            lo, hi = m.model.bounds()
            self._mover_centers[m.instance_id] = (lo + hi) / 2.0
        self._obstacle_center = None if self.layout.obstacle is None else self._mover_centers[self.layout.obstacle.instance_id]
        self._make_noise_pools(_STREAM_NOISE)
        self.renderer = SceneRenderer(self.layout, self.intrinsics, texture, self.config.threads)
        self.objects: list[SceneObject] = self.objects_at(0)

    def _make_noise_pools(self, stream: int) -> None:
        """4 images' worth of each kind of noise sample (when noise is on), drawn from the seed's
        random stream ``stream``; each frame reads random windows of them."""
        pixels = self.intrinsics.width * self.intrinsics.height
        self._pool = self._uniform_pool = self._color_pool = None
        if self.noise:
            pool_rng = self._rng(stream)
            self._pool = GaussianPool(pool_rng, 4 * pixels)
            self._uniform_pool = UniformPool(pool_rng, 4 * pixels)
            self._color_pool = QuantisedGaussianPool(pool_rng, 4 * 3 * pixels, self.config.depth_noise.color_sigma)

    def _rng(self, stream: int, *more: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, stream, *more])

    @property
    def timestamps(self) -> np.ndarray:
        """(frames,) float64 seconds, i / fps."""
        return np.arange(self.frames) / self.fps

    def __len__(self) -> int:
        return self.frames

    def pose(self, index: int) -> np.ndarray:
        """Ground-truth T_wc (4x4, metres) of frame ``index``, without rendering it."""
        return self.poses[self._check(index)].copy()

    def timestamp(self, index: int) -> float:
        """Timestamp of frame ``index``, seconds (index / fps)."""
        return self._check(index) / self.fps

    def objects_at(self, index: int) -> list[SceneObject]:
        """Object records at frame ``index`` (moving objects at their pose in that frame)."""
        out = []
        for o in self.layout.objects:
            if o.instance_id in self.mover_poses:
                out.append(object_at_pose(o, self._mover_centers[o.instance_id], self.mover_poses[o.instance_id][index]))
            else:
                out.append(o)
        return out

    def object_mesh(self, instance_id: int):
        """open3d.geometry.TriangleMesh of one object in world metres (a moving one at frame 0)."""
        import open3d as o3d

        soup = self.layout.object_soup(instance_id)
        if len(soup.triangles) == 0:
            raise KeyError(f"no object with instance id {instance_id}")
        v = soup.vertices.astype(np.float64)
        if instance_id in self.mover_poses:
            T0 = self.mover_poses[instance_id][0]
            v = v @ T0[:3, :3].T + T0[:3, 3]
        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(soup.triangles.astype(np.int32)))
        mesh.compute_vertex_normals()
        return mesh

    def render_view(self, index: int) -> RenderedView:
        """The noise-free rendering of frame ``index`` (exact depth, masks, boxes)."""
        i = self._check(index)
        return self.renderer.render(self.poses[i], self.objects_at(i), {k: p[i] for k, p in self.mover_poses.items()})

    def _check(self, index: int) -> int:
        i = int(index)
        if i < 0:
            i += self.frames
        if not 0 <= i < self.frames:
            raise IndexError(f"frame index {index} out of range for a sequence of {self.frames} frames")
        return i

    def __getitem__(self, index: int) -> RGBDFrame:
        i = self._check(index)
        view = self.render_view(i)
        color, depth = view.color, view.depth
        if self.noise:
            rng = self._rng(_STREAM_NOISE, i + 1)
            depth = noisy_depth(view.depth, view.cos_incidence, self.intrinsics.fx, rng, self.config.depth_noise,
                                self._pool, self._uniform_pool)
            color = noisy_color(view.color, self.config.depth_noise.color_sigma, rng, self._color_pool)
        object_poses = {k: p[i].copy() for k, p in self.mover_poses.items()}
        return RGBDFrame(
            color=color,
            depth=depth,
            timestamp=i / self.fps,
            index=i,
            gt_pose=self.poses[i].copy(),
            extras={"class_mask": view.class_mask, "instance_mask": view.instance_mask, "boxes": view.boxes,
                    "object_poses": object_poses},
        )

    def __iter__(self) -> Iterator[RGBDFrame]:
        """Frames in order. With ``config.render_workers`` > 1 the next frames render on worker
        threads while the caller uses the current one (at most that many frames are in flight);
        the output is identical to ``seq[i]`` because every frame has its own random stream."""
        workers = max(1, int(self.config.render_workers))
        if workers == 1 or self.frames == 1:
            for i in range(self.frames):
                yield self[i]
            return
        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="synthetic-render") as pool:
            pending: deque = deque()
            submitted = 0
            try:
                while submitted < self.frames or pending:
                    while submitted < self.frames and len(pending) < workers:
                        pending.append(pool.submit(self.__getitem__, submitted))
                        submitted += 1
                    yield pending.popleft().result()
            finally:
                for future in pending:
                    future.cancel()

    def scene_dict(self) -> dict:
        """The scene.json record of this sequence."""
        return {
            "format": "objectfusion-synthetic",
            "version": 1,
            "preset": self.preset.name,
            "seed": self.seed,
            "frames": self.frames,
            "noise": self.noise,
            "fps": self.fps,
            "intrinsics": self.intrinsics.to_dict(),
            "objects": [o.to_dict() for o in self.objects],
        }
