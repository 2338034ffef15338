"""Object and furniture models built from open3d primitives.

Every model is expressed in its own object frame: z up, standing on z = 0, centred on the origin
in x and y, its front facing -y (towards a camera that looks along +y). Sizes are metres and
follow real furniture so that the objects fill 10-40% of a 640x480 image at 1.5-3 m.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d


@dataclass
class Material:
    """A procedural surface: two colours mixed by noise and optional stripes (see texture.py).

    color_a, color_b: RGB in [0, 1]. texel_scale: texels per metre of the fine noise.
    stripe_freq: stripes per metre along the texture's u axis (0 = none); stripe_weight in [0, 1].
    """

    color_a: tuple[float, float, float]
    color_b: tuple[float, float, float]
    texel_scale: float = 220.0
    stripe_freq: float = 0.0
    stripe_weight: float = 0.0


@dataclass
class Part:
    """One triangle mesh of a model: vertices (N, 3) metres in the object frame, triangles (M, 3)."""

    vertices: np.ndarray
    triangles: np.ndarray
    material: int


@dataclass
class Model:
    """A model: its parts and the materials they index."""

    parts: list[Part] = field(default_factory=list)
    materials: list[Material] = field(default_factory=list)

    def add_material(self, material: Material) -> int:
        self.materials.append(material)
        return len(self.materials) - 1

    def add(self, mesh: o3d.geometry.TriangleMesh, material: int) -> None:
        self.parts.append(Part(np.asarray(mesh.vertices).copy(), np.asarray(mesh.triangles).copy(), material))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(min, max) corners of the axis-aligned box around all parts, object frame, metres."""
        v = np.concatenate([p.vertices for p in self.parts])
        return v.min(axis=0), v.max(axis=0)


def box(size: tuple[float, float, float], center: tuple[float, float, float]) -> o3d.geometry.TriangleMesh:
    """Axis-aligned box of full side lengths ``size`` centred at ``center`` (metres)."""
    mesh = o3d.geometry.TriangleMesh.create_box(*size)
    mesh.translate(np.asarray(center) - np.asarray(size) / 2.0)
    return mesh


def cylinder(radius: float, height: float, bottom: tuple[float, float, float], resolution: int = 24) -> o3d.geometry.TriangleMesh:
    """Vertical cylinder standing on the point ``bottom`` (metres)."""
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius, height, resolution=resolution, split=1)
    mesh.translate(np.asarray(bottom) + np.array([0.0, 0.0, height / 2.0]))
    return mesh


def cone(radius: float, height: float, bottom: tuple[float, float, float], resolution: int = 24) -> o3d.geometry.TriangleMesh:
    mesh = o3d.geometry.TriangleMesh.create_cone(radius, height, resolution=resolution, split=1)
    mesh.translate(np.asarray(bottom))
    return mesh


def sphere(radius: float, center: tuple[float, float, float], resolution: int = 12) -> o3d.geometry.TriangleMesh:
    mesh = o3d.geometry.TriangleMesh.create_sphere(radius, resolution=resolution)
    mesh.translate(np.asarray(center))
    return mesh


def _rotate_x(mesh: o3d.geometry.TriangleMesh, angle_rad: float, pivot: tuple[float, float, float]) -> o3d.geometry.TriangleMesh:
    R = o3d.geometry.get_rotation_matrix_from_xyz((angle_rad, 0.0, 0.0))
    mesh.rotate(R, center=np.asarray(pivot, dtype=np.float64))
    return mesh


def _jitter_color(rng: np.random.Generator, rgb: tuple[float, float, float], amount: float = 0.08) -> tuple[float, float, float]:
    c = np.clip(np.asarray(rgb) + rng.uniform(-amount, amount, 3), 0.03, 0.97)
    return tuple(float(x) for x in c)


def _two_tone(rng: np.random.Generator, rgb: tuple[float, float, float], **kw) -> Material:
    a = _jitter_color(rng, rgb)
    b = tuple(float(x) for x in np.clip(np.asarray(a) * rng.uniform(0.45, 0.7), 0, 1))
    return Material(a, b, **kw)


def _wood(rng: np.random.Generator) -> Material:
    return _two_tone(rng, (0.62, 0.43, 0.26), stripe_freq=float(rng.uniform(25, 45)), stripe_weight=0.45)


def chair(rng: np.random.Generator) -> Model:
    m = Model()
    frame = m.add_material(_wood(rng))
    seat = m.add_material(_two_tone(rng, tuple(rng.uniform(0.2, 0.9, 3))))
    w, d, h = 0.46, 0.46, 0.46
    for sx in (-1, 1):
        for sy in (-1, 1):
            m.add(box((0.045, 0.045, h), (sx * (w / 2 - 0.03), sy * (d / 2 - 0.03), h / 2)), frame)
    m.add(box((w, d, 0.06), (0.0, 0.0, h + 0.03)), seat)
    # backrest at the back (+y) so the seat faces the camera
    for sx in (-1, 1):
        m.add(box((0.045, 0.045, 0.42), (sx * (w / 2 - 0.03), d / 2 - 0.03, h + 0.06 + 0.21)), frame)
    m.add(box((w, 0.05, 0.24), (0.0, d / 2 - 0.03, h + 0.06 + 0.30)), seat)
    return m


def couch(rng: np.random.Generator) -> Model:
    m = Model()
    cloth = m.add_material(_two_tone(rng, tuple(rng.uniform(0.25, 0.8, 3)), texel_scale=300.0))
    cushion = m.add_material(_two_tone(rng, tuple(rng.uniform(0.25, 0.9, 3)), stripe_freq=14.0, stripe_weight=0.3))
    legs = m.add_material(_wood(rng))
    W, D = 1.7, 0.85
    for sx in (-1, 1):
        for sy in (-1, 1):
            m.add(box((0.06, 0.06, 0.1), (sx * (W / 2 - 0.08), sy * (D / 2 - 0.08), 0.05)), legs)
    m.add(box((W, D, 0.28), (0.0, 0.0, 0.24)), cloth)
    m.add(box((W, 0.22, 0.5), (0.0, D / 2 - 0.11, 0.63)), cloth)
    for sx in (-1, 1):
        m.add(box((0.18, D, 0.26), (sx * (W / 2 - 0.09), 0.0, 0.51)), cloth)
    for sx in (-1, 1):
        m.add(box((W / 2 - 0.2, D - 0.26, 0.12), (sx * (W / 4 - 0.05), -0.12, 0.44)), cushion)
    return m


def potted_plant(rng: np.random.Generator) -> Model:
    m = Model()
    pot = m.add_material(_two_tone(rng, (0.72, 0.36, 0.22), stripe_freq=18.0, stripe_weight=0.25))
    leaves = m.add_material(_two_tone(rng, (0.22, 0.55, 0.18), texel_scale=420.0))
    m.add(cylinder(0.17, 0.34, (0.0, 0.0, 0.0)), pot)
    m.add(cylinder(0.02, 0.25, (0.0, 0.0, 0.3), resolution=8), leaves)
    for _ in range(7):
        r = float(rng.uniform(0.12, 0.2))
        c = (float(rng.uniform(-0.14, 0.14)), float(rng.uniform(-0.14, 0.14)), float(rng.uniform(0.5, 0.82)))
        m.add(sphere(r, c), leaves)
    return m


def tv(rng: np.random.Generator) -> Model:
    m = Model()
    frame = m.add_material(Material((0.08, 0.08, 0.09), (0.2, 0.2, 0.22), texel_scale=300.0))
    screen = m.add_material(_two_tone(rng, tuple(rng.uniform(0.3, 0.9, 3)), texel_scale=120.0, stripe_freq=9.0, stripe_weight=0.5))
    m.add(box((0.3, 0.22, 0.03), (0.0, 0.0, 0.015)), frame)
    m.add(box((0.06, 0.04, 0.12), (0.0, 0.02, 0.09)), frame)
    m.add(box((1.0, 0.06, 0.6), (0.0, 0.0, 0.45)), frame)
    # the picture sits just in front of the bezel
    m.add(box((0.93, 0.01, 0.53), (0.0, -0.031, 0.45)), screen)
    return m


def dining_table(rng: np.random.Generator) -> Model:
    m = Model()
    top = m.add_material(_wood(rng))
    legs = m.add_material(_two_tone(rng, (0.35, 0.24, 0.15)))
    W, D, H = 1.3, 0.8, 0.74
    m.add(box((W, D, 0.04), (0.0, 0.0, H - 0.02)), top)
    for sx in (-1, 1):
        for sy in (-1, 1):
            m.add(box((0.06, 0.06, H - 0.04), (sx * (W / 2 - 0.06), sy * (D / 2 - 0.06), (H - 0.04) / 2)), legs)
    return m


def laptop(rng: np.random.Generator) -> Model:
    m = Model()
    shell = m.add_material(_two_tone(rng, (0.6, 0.62, 0.66), texel_scale=300.0))
    keys = m.add_material(Material((0.1, 0.1, 0.12), (0.45, 0.45, 0.5), texel_scale=500.0, stripe_freq=60.0, stripe_weight=0.6))
    W, D = 0.36, 0.25
    m.add(box((W, D, 0.02), (0.0, 0.0, 0.01)), shell)
    m.add(box((W - 0.04, D * 0.55, 0.004), (0.0, -0.02, 0.022)), keys)
    lid = box((W, 0.012, 0.24), (0.0, D / 2 - 0.006, 0.02 + 0.12))
    _rotate_x(lid, np.radians(-15.0), (0.0, D / 2, 0.02))
    m.add(lid, shell)
    screen = box((W - 0.04, 0.004, 0.2), (0.0, D / 2 - 0.014, 0.02 + 0.12))
    _rotate_x(screen, np.radians(-15.0), (0.0, D / 2, 0.02))
    m.add(screen, m.add_material(_two_tone(rng, tuple(rng.uniform(0.2, 0.9, 3)), texel_scale=150.0)))
    return m


def cup(rng: np.random.Generator) -> Model:
    m = Model()
    mat = m.add_material(_two_tone(rng, tuple(rng.uniform(0.3, 0.95, 3)), stripe_freq=40.0, stripe_weight=0.4))
    m.add(cylinder(0.05, 0.12, (0.0, 0.0, 0.0)), mat)
    m.add(box((0.015, 0.04, 0.07), (0.06, 0.0, 0.06)), mat)
    return m


def bottle(rng: np.random.Generator) -> Model:
    m = Model()
    glass = m.add_material(_two_tone(rng, (0.15, 0.45, 0.25), texel_scale=350.0))
    label = m.add_material(_two_tone(rng, tuple(rng.uniform(0.5, 0.95, 3)), stripe_freq=50.0, stripe_weight=0.5))
    m.add(cylinder(0.045, 0.2, (0.0, 0.0, 0.0)), glass)
    m.add(cylinder(0.047, 0.08, (0.0, 0.0, 0.06)), label)
    m.add(cone(0.045, 0.05, (0.0, 0.0, 0.2)), glass)
    m.add(cylinder(0.016, 0.08, (0.0, 0.0, 0.22), resolution=12), glass)
    return m


def book(rng: np.random.Generator) -> Model:
    # standing upright so it is seen from a standing camera height
    m = Model()
    cover = m.add_material(_two_tone(rng, tuple(rng.uniform(0.2, 0.9, 3)), stripe_freq=22.0, stripe_weight=0.35))
    pages = m.add_material(Material((0.93, 0.9, 0.82), (0.7, 0.68, 0.6), texel_scale=500.0, stripe_freq=120.0, stripe_weight=0.3))
    m.add(box((0.17, 0.045, 0.24), (0.0, 0.0, 0.12)), cover)
    m.add(box((0.16, 0.035, 0.228), (0.006, 0.0, 0.12)), pages)
    return m


def keyboard(rng: np.random.Generator) -> Model:
    m = Model()
    body = m.add_material(_two_tone(rng, (0.2, 0.2, 0.23), texel_scale=300.0))
    keys = m.add_material(Material((0.85, 0.85, 0.85), (0.3, 0.3, 0.32), texel_scale=500.0, stripe_freq=55.0, stripe_weight=0.6))
    m.add(box((0.45, 0.15, 0.025), (0.0, 0.0, 0.0125)), body)
    m.add(box((0.42, 0.12, 0.006), (0.0, -0.005, 0.028)), keys)
    return m


def person(rng: np.random.Generator) -> Model:
    m = Model()
    skin = m.add_material(_two_tone(rng, (0.85, 0.65, 0.5), texel_scale=300.0))
    shirt = m.add_material(_two_tone(rng, tuple(rng.uniform(0.2, 0.9, 3)), stripe_freq=12.0, stripe_weight=0.4))
    trousers = m.add_material(_two_tone(rng, (0.15, 0.2, 0.4), texel_scale=350.0))
    for sx in (-1, 1):
        m.add(box((0.14, 0.16, 0.85), (sx * 0.1, 0.0, 0.425)), trousers)
        m.add(box((0.09, 0.1, 0.6), (sx * 0.25, 0.0, 1.12)), shirt)
    m.add(box((0.42, 0.24, 0.6), (0.0, 0.0, 1.15)), shirt)
    m.add(box((0.1, 0.1, 0.08), (0.0, 0.0, 1.49)), skin)
    m.add(sphere(0.11, (0.0, 0.0, 1.63)), skin)
    return m


def cabinet(rng: np.random.Generator) -> Model:
    """Unlabelled furniture (no COCO class) that carries the tv."""
    m = Model()
    m.add(box((1.2, 0.45, 0.5), (0.0, 0.0, 0.25)), m.add_material(_wood(rng)))
    m.add(box((0.5, 0.01, 0.3), (-0.3, -0.23, 0.25)), m.add_material(_two_tone(rng, (0.75, 0.72, 0.65))))
    return m


def shelf(rng: np.random.Generator) -> Model:
    """Unlabelled tall shelf placed against a wall."""
    m = Model()
    wood = m.add_material(_wood(rng))
    things = m.add_material(_two_tone(rng, tuple(rng.uniform(0.2, 0.9, 3)), stripe_freq=30.0, stripe_weight=0.6))
    for z in (0.02, 0.5, 1.0, 1.5, 1.9):
        m.add(box((0.9, 0.35, 0.04), (0.0, 0.0, z)), wood)
    for sx in (-1, 1):
        m.add(box((0.04, 0.35, 1.92), (sx * 0.45, 0.0, 0.96)), wood)
    for z in (0.04, 0.52, 1.02):
        m.add(box((0.8, 0.25, 0.3), (0.0, 0.0, z + 0.15)), things)
    return m


# COCO class name -> model builder (names must be in detection.vocabulary.COCO80)
OBJECT_BUILDERS = {
    "chair": chair,
    "couch": couch,
    "potted plant": potted_plant,
    "tv": tv,
    "dining table": dining_table,
    "laptop": laptop,
    "cup": cup,
    "bottle": bottle,
    "book": book,
    "keyboard": keyboard,
    "person": person,
}

# unlabelled furniture (class mask 0)
FURNITURE_BUILDERS = {"cabinet": cabinet, "shelf": shelf}
