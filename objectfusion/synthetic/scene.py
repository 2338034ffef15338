"""Scene layout: the room, furniture and labelled objects of a preset, as world-frame meshes.

World frame: z up, floor at z = 0, the room spans x in [-width/2, width/2] and
y in [-depth/2, depth/2]; the camera stays on the -y side looking towards +y. Metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from detection.vocabulary import class_id as coco_class_id
from objectfusion.synthetic import shapes
from objectfusion.synthetic.config import SyntheticConfig
from objectfusion.synthetic.presets import Preset
from objectfusion.synthetic.shapes import Material, Model


@dataclass
class SceneObject:
    """A labelled object of a synthetic scene.

    instance_id: 1.. (the value in instance masks). class_name / class_id: COCO-80 name and
    0-based id (class masks store class_id + 1). center: (3,) world metres, centre of the object's
    3D box; extent: (3,) full side lengths of the box in the object frame, metres; rotation: 3x3
    R_wo (object-to-world), so a box corner is center + rotation @ (+-extent / 2). For a moving
    object these describe its pose at frame 0. moving: True for an object that moves during the
    sequence (the obstacle of the 'moving' and 'walking' presets, the chair pulled in 'walking').
    """

    instance_id: int
    class_name: str
    class_id: int
    center: np.ndarray
    extent: np.ndarray
    rotation: np.ndarray
    moving: bool = False

    def corners(self) -> np.ndarray:
        """(8, 3) world corners of the 3D box, metres."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
        return self.center + (signs * (self.extent / 2.0)) @ self.rotation.T

    def to_dict(self) -> dict:
        return {
            "instance_id": int(self.instance_id),
            "class_name": self.class_name,
            "class_id": int(self.class_id),
            "center": [float(x) for x in self.center],
            "extent": [float(x) for x in self.extent],
            "rotation": [[float(x) for x in row] for row in self.rotation],
            "moving": bool(self.moving),
        }

    @classmethod
    def from_dict(cls, d: dict, where: str = "scene.json") -> "SceneObject":
        try:
            return cls(
                instance_id=int(d["instance_id"]),
                class_name=str(d["class_name"]),
                class_id=int(d["class_id"]),
                center=np.asarray(d["center"], dtype=np.float64).reshape(3),
                extent=np.asarray(d["extent"], dtype=np.float64).reshape(3),
                rotation=np.asarray(d["rotation"], dtype=np.float64).reshape(3, 3),
                moving=bool(d.get("moving", False)),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{where}: bad object record {d!r}: expected instance_id, class_name, class_id, "
                             f"center (3), extent (3), rotation (3x3), moving ({e})") from None


@dataclass
class MeshSoup:
    """Triangles with per-triangle labels, ready for a RaycastingScene.

    vertices (N, 3) float32 metres; triangles (M, 3) uint32; material (M,) int32 index into the
    scene's material list; instance (M,) uint16 (0 = unlabelled); class_label (M,) uint8
    (class_id + 1, 0 = background).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    material: np.ndarray
    instance: np.ndarray
    class_label: np.ndarray


@dataclass
class PlacedModel:
    model: Model
    T_wo: np.ndarray  # 4x4 object-to-world
    instance_id: int = 0
    class_label: int = 0  # class_id + 1, 0 = unlabelled
    material_offset: int = 0


@dataclass
class SceneLayout:
    """Everything static and moving in a scene (world frame, metres)."""

    objects: list[SceneObject]
    placed: list[PlacedModel]  # static models, labelled and not
    materials: list[Material]
    obstacle: PlacedModel | None = None  # model in its object frame; its T_wo changes per frame
    cluster_center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    # a labelled object the obstacle moves (preset.pushed); T_wo is its pose at frame 0
    pushed: PlacedModel | None = None

    @property
    def movers(self) -> list[PlacedModel]:
        """The models that move, each in its own object frame: the obstacle, then the pushed object."""
        return [p for p in (self.obstacle, self.pushed) if p is not None]

    def static_soup(self) -> MeshSoup:
        return _soup(self.placed)

    def object_soup(self, instance_id: int) -> MeshSoup:
        """The labelled object's mesh alone: world frame for static objects, object frame for a mover."""
        for m in self.movers:
            if m.instance_id == instance_id:
                return _soup([PlacedModel(m.model, np.eye(4), instance_id, m.class_label, m.material_offset)])
        return _soup([p for p in self.placed if p.instance_id == instance_id])

    def obstacle_soup(self) -> MeshSoup | None:
        return None if self.obstacle is None else self.object_soup(self.obstacle.instance_id)


def _soup(placed: list[PlacedModel]) -> MeshSoup:
    verts, tris, mats, inst, cls = [], [], [], [], []
    offset = 0
    for p in placed:
        R, t = p.T_wo[:3, :3], p.T_wo[:3, 3]
        for part in p.model.parts:
            verts.append(part.vertices @ R.T + t)
            tris.append(part.triangles + offset)
            offset += len(part.vertices)
            k = len(part.triangles)
            mats.append(np.full(k, p.material_offset + part.material, np.int32))
            inst.append(np.full(k, p.instance_id, np.uint16))
            cls.append(np.full(k, p.class_label, np.uint8))
    return MeshSoup(
        vertices=np.concatenate(verts).astype(np.float32),
        triangles=np.concatenate(tris).astype(np.uint32),
        material=np.concatenate(mats),
        instance=np.concatenate(inst),
        class_label=np.concatenate(cls),
    )


def yaw_matrix(yaw_rad: float) -> np.ndarray:
    """3x3 rotation about world z by ``yaw_rad``."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def room_model(rng: np.random.Generator, cfg: SyntheticConfig) -> Model:
    """Floor (planks), four walls (noisy plaster), ceiling and a rug; unlabelled."""
    W, D, H = cfg.room.width, cfg.room.depth, cfg.room.height
    m = Model()
    floor = m.add_material(Material((0.66, 0.5, 0.34), (0.36, 0.25, 0.16), texel_scale=180.0, stripe_freq=6.5, stripe_weight=0.5))
    ceiling = m.add_material(Material((0.92, 0.92, 0.9), (0.7, 0.7, 0.68), texel_scale=90.0))
    rug = m.add_material(Material(tuple(rng.uniform(0.4, 0.9, 3)), tuple(rng.uniform(0.1, 0.4, 3)), texel_scale=260.0,
                                  stripe_freq=4.0, stripe_weight=0.6))
    t = 0.1  # slab thickness; only the inner faces are ever seen
    m.add(shapes.box((W, D, t), (0.0, 0.0, -t / 2)), floor)
    m.add(shapes.box((W, D, t), (0.0, 0.0, H + t / 2)), ceiling)
    for k, (size, center) in enumerate([
        ((W, t, H), (0.0, D / 2 + t / 2, H / 2)),
        ((W, t, H), (0.0, -D / 2 - t / 2, H / 2)),
        ((t, D, H), (W / 2 + t / 2, 0.0, H / 2)),
        ((t, D, H), (-W / 2 - t / 2, 0.0, H / 2)),
    ]):
        base = rng.uniform(0.45, 0.85, 3)
        wall = m.add_material(Material(tuple(base), tuple(base * rng.uniform(0.4, 0.7)), texel_scale=float(rng.uniform(110, 160)),
                                       stripe_freq=float(rng.choice([0.0, 3.0, 5.0])), stripe_weight=float(rng.uniform(0.0, 0.35))))
        m.add(shapes.box(size, center), wall)
    m.add(shapes.box((2.2, 1.6, 0.01), (0.0, cfg.room.cluster_offset, 0.005)), rug)
    return m


def build_layout(preset: Preset, cfg: SyntheticConfig, rng: np.random.Generator) -> SceneLayout:
    """Place the preset's models in the room with seeded jitter; labelled ones become SceneObjects."""
    room = cfg.room
    center = np.array([0.0, room.cluster_offset, 0.0])
    placed: list[PlacedModel] = []
    materials: list[Material] = []
    objects: list[SceneObject] = []

    def place(model: Model, T_wo: np.ndarray, instance_id: int, label: int) -> PlacedModel:
        p = PlacedModel(model, T_wo, instance_id, label, len(materials))
        materials.extend(model.materials)
        return p

    if preset.pushed is not None:
        if preset.walk != "through" or preset.obstacle is None:
            raise ValueError(f"preset {preset.name!r}: only an obstacle on a 'through' walk can move placement {preset.pushed}")
        if not 0 <= preset.pushed < len(preset.placements) or preset.placements[preset.pushed].name not in shapes.OBJECT_BUILDERS:
            raise ValueError(f"preset {preset.name!r}: pushed={preset.pushed} is not the index of a labelled placement")
    pushed = None
    placed.append(place(room_model(rng, cfg), np.eye(4), 0, 0))
    poses: list[np.ndarray] = []  # T_wo of each placement, so others can stand on it
    tops: list[float] = []  # top height of each placement's model, object frame
    next_id = 1
    for k, pl in enumerate(preset.placements):
        labelled = pl.name in shapes.OBJECT_BUILDERS
        builder = shapes.OBJECT_BUILDERS.get(pl.name) or shapes.FURNITURE_BUILDERS.get(pl.name)
        if builder is None:
            raise ValueError(f"preset {preset.name!r}: placement {k} names unknown model {pl.name!r}")
        model = builder(rng)
        jitter = room.position_jitter if pl.on is None else room.position_jitter * 0.4
        xy = np.array([pl.x, pl.y]) + rng.uniform(-jitter, jitter, 2)
        yaw = np.radians(pl.yaw_deg + rng.uniform(-room.yaw_jitter_deg, room.yaw_jitter_deg))
        if pl.on is None:
            T = _pose(yaw_matrix(yaw), center + np.array([xy[0], xy[1], 0.0]))
        else:
            if not 0 <= pl.on < k:
                raise ValueError(f"preset {preset.name!r}: placement {k} stands on {pl.on}, which is not an earlier placement")
            T = poses[pl.on] @ _pose(yaw_matrix(yaw), np.array([xy[0], xy[1], tops[pl.on]]))
        poses.append(T)
        tops.append(float(model.bounds()[1][2]))
        if labelled:
            cid = coco_class_id(pl.name)
            moved = k == preset.pushed
            p = place(model, T, next_id, cid + 1)
            if moved:
                pushed = p  # rendered per frame at its moving pose, not part of the static scene
            else:
                placed.append(p)
            objects.append(_scene_object(model, T, next_id, pl.name, cid, moving=moved))
            next_id += 1
        else:
            placed.append(place(model, T, 0, 0))

    obstacle = None
    if preset.obstacle is not None:
        builder = shapes.OBJECT_BUILDERS.get(preset.obstacle)
        if builder is None:
            raise ValueError(f"preset {preset.name!r}: obstacle {preset.obstacle!r} has no model")
        model = builder(rng)
        cid = coco_class_id(preset.obstacle)
        obstacle = place(model, np.eye(4), next_id, cid + 1)
        objects.append(_scene_object(model, np.eye(4), next_id, preset.obstacle, cid, moving=True))
    return SceneLayout(objects=objects, placed=placed, materials=materials, obstacle=obstacle, cluster_center=center,
                       pushed=pushed)


def _scene_object(model: Model, T_wo: np.ndarray, instance_id: int, name: str, cid: int, moving: bool) -> SceneObject:
    lo, hi = model.bounds()
    R = T_wo[:3, :3]
    return SceneObject(
        instance_id=instance_id,
        class_name=name,
        class_id=cid,
        center=R @ ((lo + hi) / 2.0) + T_wo[:3, 3],
        extent=hi - lo,
        rotation=R.copy(),
        moving=moving,
    )


def object_at_pose(obj: SceneObject, local_center: np.ndarray, T_wo: np.ndarray) -> SceneObject:
    """The record of a moving object at pose ``T_wo`` (``local_center``: box centre in its object frame)."""
    return SceneObject(obj.instance_id, obj.class_name, obj.class_id, T_wo[:3, :3] @ local_center + T_wo[:3, 3],
                       obj.extent.copy(), T_wo[:3, :3].copy(), obj.moving)
