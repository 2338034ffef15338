"""Random office layouts of the evaluation-only generator (no presets: everything from the seed).

A room of random size and colours; a desk (COCO 'dining table') near the middle, turned a little;
one or two swivel chairs pushed in against its front edge (their seats under the desk top, so a
chair touches the table in most views); a random subset of desk objects placed on the top
without overlapping (the monitor and keyboard where people put them, the rest anywhere free),
always with at least one small object (mouse or cup); a plant on the floor beside the desk and an
unlabelled bookcase against the back wall. World frame as in the project's generator: z up,
floor z = 0, metres; the camera works on the -y side.
"""

from __future__ import annotations

import numpy as np

from detection.vocabulary import class_id as coco_class_id
from objectfusion.synthetic.scene import PlacedModel, SceneLayout, SceneObject, yaw_matrix
from objectfusion.synthetic.shapes import Material, Model, box
from objectfusion.synthetic_eval.models import EVAL_FURNITURE_BUILDERS, EVAL_OBJECT_BUILDERS, _hsv_material

# desk objects other than monitor and keyboard, drawn per scene
_LOOSE = ("laptop", "cup", "bottle", "book", "mouse")


def _pose(yaw: float, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = yaw_matrix(yaw)
    T[:3, 3] = t
    return T


def _room(rng: np.random.Generator, W: float, D: float, H: float) -> Model:
    m = Model()
    floor = m.add_material(_hsv_material(rng, sat=(0.05, 0.4), val=(0.35, 0.75), texel=(60.0, 120.0),
                                         stripes=float(rng.choice([0.0, 2.5, 4.0]))))
    ceiling = m.add_material(Material((0.9, 0.9, 0.88), (0.75, 0.75, 0.72), texel_scale=70.0))
    t = 0.1
    m.add(box((W, D, t), (0.0, 0.0, -t / 2)), floor)
    m.add(box((W, D, t), (0.0, 0.0, H + t / 2)), ceiling)
    for size, center in [((W, t, H), (0.0, D / 2 + t / 2, H / 2)), ((W, t, H), (0.0, -D / 2 - t / 2, H / 2)),
                         ((t, D, H), (W / 2 + t / 2, 0.0, H / 2)), ((t, D, H), (-W / 2 - t / 2, 0.0, H / 2))]:
        m.add(box(size, center), m.add_material(_hsv_material(rng, sat=(0.05, 0.5), val=(0.5, 0.9), texel=(50.0, 90.0))))
    return m


def _object(model: Model, T: np.ndarray, iid: int, name: str) -> SceneObject:
    lo, hi = model.bounds()
    R = T[:3, :3]
    return SceneObject(iid, name, coco_class_id(name), R @ ((lo + hi) / 2) + T[:3, 3], hi - lo, R.copy())


def build_eval_layout(rng: np.random.Generator) -> tuple[SceneLayout, np.ndarray]:
    """(the layout, (K, 3) world centres of the desk objects for the camera's gaze tour)."""
    W, D, H = float(rng.uniform(5.0, 7.0)), float(rng.uniform(4.5, 6.0)), float(rng.uniform(2.5, 3.0))
    placed: list[PlacedModel] = []
    materials: list[Material] = []
    objects: list[SceneObject] = []

    def add(model: Model, T: np.ndarray, name: str | None) -> None:
        iid = 0
        label = 0
        if name is not None:
            iid = len(objects) + 1
            label = coco_class_id(name) + 1
            objects.append(_object(model, T, iid, name))
        placed.append(PlacedModel(model, T, iid, label, len(materials)))
        materials.extend(model.materials)

    add(_room(rng, W, D, H), np.eye(4), None)
    center = np.array([float(rng.uniform(-0.4, 0.4)), float(rng.uniform(0.2, 0.6)), 0.0])
    desk_yaw = np.radians(float(rng.uniform(-20.0, 20.0)))
    desk = EVAL_OBJECT_BUILDERS["dining table"](rng)
    T_desk = _pose(desk_yaw, center)
    add(desk, T_desk, "dining table")
    lo, hi = desk.bounds()
    dw, dd, top = float(hi[0] - lo[0]), float(hi[1] - lo[1]), float(hi[2])

    def on_desk(x: float, y: float, yaw_deg: float) -> np.ndarray:
        return T_desk @ _pose(np.radians(yaw_deg), (x, y, top))

    # chairs pushed in: seat centre 0.1-0.2 m in front of the desk edge, so the seat is under the top
    n_chairs = int(rng.integers(1, 3))
    xs = [0.0] if n_chairs == 1 else [-dw / 4, dw / 4]
    for x in xs:
        chair = EVAL_OBJECT_BUILDERS["chair"](rng)
        y = -dd / 2 - float(rng.uniform(0.05, 0.18))
        # yaw 180: the backrest towards the camera, the sitter would face the desk
        yaw = np.radians(180.0 + float(rng.uniform(-25, 25)))
        add(chair, T_desk @ _pose(yaw, (x + float(rng.uniform(-0.1, 0.1)), y, 0.0)), "chair")

    # the desk top, as occupied discs (x, y, radius) in the desk frame
    taken: list[tuple[float, float, float]] = []
    anchors: list[np.ndarray] = []

    def put(name: str, x: float, y: float, yaw_deg: float) -> None:
        model = EVAL_OBJECT_BUILDERS[name](rng)
        mlo, mhi = model.bounds()
        taken.append((x, y, 0.5 * float(np.hypot(mhi[0] - mlo[0], mhi[1] - mlo[1]))))
        T = on_desk(x, y, yaw_deg)
        add(model, T, name)
        anchors.append(objects[-1].center.copy())

    def free_spot(radius: float) -> tuple[float, float] | None:
        for _ in range(60):
            x = float(rng.uniform(-dw / 2 + 0.08 + radius, dw / 2 - 0.08 - radius))
            y = float(rng.uniform(-dd / 2 + 0.05 + radius, dd / 2 - 0.08 - radius))
            if all(np.hypot(x - a, y - b) > radius + r + 0.03 for a, b, r in taken):
                return x, y
        return None

    put("tv", float(rng.uniform(-dw / 4, dw / 4)), dd / 2 - 0.16, float(rng.uniform(-15, 15)))
    kx = float(rng.uniform(-0.15, 0.15))
    put("keyboard", kx, -dd / 2 + 0.16, float(rng.uniform(-8, 8)))
    loose = [n for n in _LOOSE if rng.random() < 0.7]
    if not ({"mouse", "cup"} & set(loose)):
        loose.append(str(rng.choice(["mouse", "cup"])))
    loose.sort(key=lambda n: n != "mouse")  # the mouse's place is fixed: claim it first
    for name in loose:
        if name == "mouse":  # beside the keyboard, on the right, where a mouse usually lies
            spot = (kx + 0.31 + float(rng.uniform(0.0, 0.06)), -dd / 2 + 0.16 + float(rng.uniform(-0.03, 0.05)))
        else:
            radius = {"laptop": 0.22, "book": 0.17, "cup": 0.07, "bottle": 0.06}[name]
            spot = free_spot(radius)
        if spot is not None:
            put(name, spot[0], spot[1], float(rng.uniform(-40, 40)))

    plant_side = float(rng.choice([-1.0, 1.0]))
    add(EVAL_OBJECT_BUILDERS["potted plant"](rng),
        T_desk @ _pose(0.0, (plant_side * (dw / 2 + float(rng.uniform(0.3, 0.5))), float(rng.uniform(-0.1, 0.3)), 0.0)),
        "potted plant")
    add(EVAL_FURNITURE_BUILDERS["bookcase"](rng), _pose(0.0, (float(rng.uniform(-1.5, 1.5)), D / 2 - 0.2, 0.0)), None)
    layout = SceneLayout(objects=objects, placed=placed, materials=materials, cluster_center=center.copy())
    return layout, np.asarray(anchors)
