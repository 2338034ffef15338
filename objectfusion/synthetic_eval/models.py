"""Object models of the evaluation-only generator, built independently of synthetic/shapes.py.

Same object-frame convention as the project's generator (z up, standing on z = 0, centred in x
and y, front towards -y; metres) so both render with one renderer, but every model is a
different design with its own proportions drawn from a range per seed: a swivel office chair on
a five-spoke base instead of a four-legged wooden one, a desk on two panel ends instead of a
four-legged table, a slim monitor on a round foot, a tapered mug with a ring handle, a
rectangular bottle, books lying flat in stacks, a computer mouse, a laptop opened wider, a plant
of cones in a square planter. Colours come from an HSV draw, not from the project's palette.
"""

from __future__ import annotations

import colorsys

import numpy as np
import open3d as o3d

from objectfusion.synthetic.shapes import Material, Model, box, cylinder


def _hsv_material(rng: np.random.Generator, hue: float | None = None, sat=(0.25, 0.8), val=(0.35, 0.9),
                  texel=(90.0, 160.0), stripes: float = 0.0) -> Material:
    """Two colours of one hue (a light and a dark shade), fine noise at ``texel`` texels per metre."""
    h = float(rng.uniform(0, 1)) if hue is None else hue
    s, v = float(rng.uniform(*sat)), float(rng.uniform(*val))
    a = colorsys.hsv_to_rgb(h, s, v)
    b = colorsys.hsv_to_rgb((h + rng.uniform(-0.04, 0.04)) % 1.0, min(1.0, s * 1.2), v * float(rng.uniform(0.35, 0.6)))
    return Material(tuple(a), tuple(b), texel_scale=float(rng.uniform(*texel)), stripe_freq=stripes,
                    stripe_weight=0.3 if stripes else 0.0)


def _grey(rng: np.random.Generator, level: float, texel: float = 140.0) -> Material:
    g = float(np.clip(level + rng.uniform(-0.05, 0.05), 0.03, 0.97))
    return Material((g, g, g * 1.02), (g * 0.55, g * 0.55, g * 0.6), texel_scale=texel)


def _rotated(mesh: o3d.geometry.TriangleMesh, rx: float = 0.0, rz: float = 0.0, pivot=(0.0, 0.0, 0.0)):
    R = o3d.geometry.get_rotation_matrix_from_xyz((rx, 0.0, rz))
    mesh.rotate(R, center=np.asarray(pivot, dtype=np.float64))
    return mesh


def _tapered(r_bottom: float, r_top: float, height: float, bottom=(0.0, 0.0, 0.0), resolution: int = 20):
    """A frustum (open3d cylinder with its top ring scaled), standing on ``bottom``."""
    mesh = o3d.geometry.TriangleMesh.create_cylinder(1.0, height, resolution=resolution, split=1)
    v = np.asarray(mesh.vertices).copy()
    frac = (v[:, 2] + height / 2.0) / height  # 0 at the bottom ring, 1 at the top
    radius = r_bottom + (r_top - r_bottom) * frac
    v[:, :2] *= radius[:, None]
    v[:, 2] += height / 2.0
    v += np.asarray(bottom)
    mesh.vertices = o3d.utility.Vector3dVector(v)
    return mesh


def office_chair(rng: np.random.Generator) -> Model:
    """Swivel chair: five spokes, a gas column, a round seat and a curved-looking backrest."""
    m = Model()
    metal = m.add_material(_grey(rng, 0.2, 200.0))
    fabric = m.add_material(_hsv_material(rng, texel=(150.0, 260.0)))
    seat_h = float(rng.uniform(0.44, 0.52))
    r_seat = float(rng.uniform(0.22, 0.27))
    for k in range(5):
        spoke = box((0.3, 0.05, 0.04), (0.15, 0.0, 0.06))
        m.add(_rotated(spoke, rz=2 * np.pi * k / 5 + 0.3), metal)
        a = 2 * np.pi * k / 5 + 0.3
        m.add(cylinder(0.03, 0.05, (0.28 * np.cos(a), 0.28 * np.sin(a), 0.0), resolution=10), metal)
    m.add(cylinder(0.03, seat_h - 0.1, (0.0, 0.0, 0.08), resolution=12), metal)
    m.add(cylinder(r_seat, 0.08, (0.0, 0.0, seat_h - 0.08), resolution=28), fabric)
    back_h = float(rng.uniform(0.4, 0.55))
    m.add(box((0.04, 0.04, 0.2), (0.0, r_seat - 0.02, seat_h + 0.08)), metal)
    back = box((2 * r_seat * 0.9, 0.07, back_h), (0.0, r_seat, seat_h + 0.16 + back_h / 2))
    m.add(_rotated(back, rx=np.radians(-8.0), pivot=(0.0, r_seat, seat_h + 0.16)), fabric)
    return m


def desk(rng: np.random.Generator) -> Model:
    """Desk on two solid panel ends joined by a modesty panel at the back (COCO 'dining table')."""
    m = Model()
    top = m.add_material(_hsv_material(rng, hue=float(rng.uniform(0.05, 0.12)), sat=(0.2, 0.5), val=(0.55, 0.85),
                                       stripes=float(rng.uniform(8.0, 20.0))))
    panel = m.add_material(_grey(rng, float(rng.uniform(0.3, 0.85))))
    W, D, H = float(rng.uniform(1.2, 1.6)), float(rng.uniform(0.65, 0.8)), float(rng.uniform(0.72, 0.76))
    m.add(box((W, D, 0.03), (0.0, 0.0, H - 0.015)), top)
    for sx in (-1, 1):
        m.add(box((0.03, D * 0.9, H - 0.03), (sx * (W / 2 - 0.04), 0.0, (H - 0.03) / 2)), panel)
    m.add(box((W - 0.1, 0.02, 0.35), (0.0, D / 2 - 0.06, H - 0.03 - 0.175)), panel)
    return m


def monitor(rng: np.random.Generator) -> Model:
    """Slim monitor on a round foot and a neck (COCO 'tv')."""
    m = Model()
    body = m.add_material(_grey(rng, float(rng.choice([0.12, 0.8])), 240.0))
    picture = m.add_material(_hsv_material(rng, sat=(0.4, 0.9), val=(0.5, 0.95), texel=(60.0, 110.0)))
    w = float(rng.uniform(0.5, 0.62))
    h = w * 0.58
    m.add(cylinder(0.11, 0.015, (0.0, 0.0, 0.0), resolution=24), body)
    m.add(box((0.04, 0.03, 0.14), (0.0, 0.03, 0.085)), body)
    m.add(box((w, 0.025, h), (0.0, 0.0, 0.15 + h / 2)), body)
    m.add(box((w - 0.03, 0.006, h - 0.03), (0.0, -0.0155, 0.15 + h / 2)), picture)
    return m


def wide_laptop(rng: np.random.Generator) -> Model:
    """Laptop with its lid opened 100-115 degrees."""
    m = Model()
    shell = m.add_material(_grey(rng, float(rng.uniform(0.25, 0.75)), 220.0))
    deck = m.add_material(Material((0.05, 0.05, 0.06), (0.55, 0.55, 0.6), texel_scale=260.0, stripe_freq=45.0, stripe_weight=0.5))
    screen = m.add_material(_hsv_material(rng, sat=(0.3, 0.8), val=(0.5, 0.9), texel=(70.0, 120.0)))
    W, D = float(rng.uniform(0.3, 0.38)), float(rng.uniform(0.21, 0.25))
    m.add(box((W, D, 0.018), (0.0, 0.0, 0.009)), shell)
    m.add(box((W - 0.05, D * 0.45, 0.003), (0.0, -0.03, 0.0195)), deck)
    tilt = -np.radians(float(rng.uniform(10.0, 25.0)))  # beyond vertical, away from the user
    lid = box((W, 0.01, D), (0.0, D / 2 - 0.005, 0.018 + D / 2))
    m.add(_rotated(lid, rx=tilt, pivot=(0.0, D / 2, 0.018)), shell)
    pic = box((W - 0.03, 0.003, D - 0.03), (0.0, D / 2 - 0.012, 0.018 + D / 2))
    m.add(_rotated(pic, rx=tilt, pivot=(0.0, D / 2, 0.018)), screen)
    return m


def flat_keyboard(rng: np.random.Generator) -> Model:
    """Keyboard with a numeric block (wider) and a raised back edge."""
    m = Model()
    body = m.add_material(_grey(rng, float(rng.choice([0.15, 0.85])), 260.0))
    keys = m.add_material(Material((0.7, 0.7, 0.72), (0.12, 0.12, 0.14), texel_scale=300.0, stripe_freq=48.0, stripe_weight=0.7))
    W = float(rng.uniform(0.42, 0.48))
    m.add(box((W, 0.16, 0.02), (0.0, 0.0, 0.01)), body)
    m.add(box((W, 0.03, 0.012), (0.0, 0.065, 0.026)), body)
    m.add(box((W - 0.03, 0.12, 0.008), (0.0, -0.01, 0.024)), keys)
    return m


def computer_mouse(rng: np.random.Generator) -> Model:
    """Computer mouse: a flattened ellipsoid on a thin sole (COCO 'mouse'), 10-12 cm long."""
    m = Model()
    shell = m.add_material(_hsv_material(rng, sat=(0.0, 0.5), val=(0.2, 0.9), texel=(200.0, 300.0)))
    L = float(rng.uniform(0.1, 0.12))
    e = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=14)
    v = np.asarray(e.vertices) * np.array([0.032, L / 2, 0.03])
    v[:, 2] = np.maximum(v[:, 2], -0.012) + 0.012  # flat bottom resting on z = 0
    e.vertices = o3d.utility.Vector3dVector(v)
    m.add(e, shell)
    return m


def mug(rng: np.random.Generator) -> Model:
    """Tapered mug with a ring handle (a torus)."""
    m = Model()
    glaze = m.add_material(_hsv_material(rng, sat=(0.2, 0.9), val=(0.5, 0.95), texel=(120.0, 220.0)))
    r0, r1, h = float(rng.uniform(0.035, 0.042)), float(rng.uniform(0.044, 0.05)), float(rng.uniform(0.09, 0.11))
    m.add(_tapered(r0, r1, h), glaze)
    ring = o3d.geometry.TriangleMesh.create_torus(torus_radius=0.026, tube_radius=0.007, radial_resolution=16, tubular_resolution=8)
    _rotated(ring, rx=np.pi / 2)
    ring.translate((r1 + 0.015, 0.0, h * 0.55))
    m.add(ring, glaze)
    return m


def square_bottle(rng: np.random.Generator) -> Model:
    """Rectangular bottle with a shoulder, neck and cap."""
    m = Model()
    body = m.add_material(_hsv_material(rng, sat=(0.3, 0.9), val=(0.3, 0.8), texel=(150.0, 250.0)))
    cap = m.add_material(_grey(rng, float(rng.uniform(0.1, 0.9)), 300.0))
    w, h = float(rng.uniform(0.06, 0.08)), float(rng.uniform(0.17, 0.23))
    m.add(box((w, w * 0.7, h), (0.0, 0.0, h / 2)), body)
    m.add(_tapered(w * 0.5, 0.015, 0.04, (0.0, 0.0, h), resolution=12), body)
    m.add(cylinder(0.016, 0.035, (0.0, 0.0, h + 0.04), resolution=12), cap)
    return m


def book_stack(rng: np.random.Generator) -> Model:
    """Two or three books lying flat, each turned a little (one COCO 'book' instance)."""
    m = Model()
    z = 0.0
    for k in range(int(rng.integers(2, 4))):
        cover = m.add_material(_hsv_material(rng, sat=(0.4, 0.9), val=(0.3, 0.85), texel=(100.0, 180.0)))
        w, d, t = float(rng.uniform(0.17, 0.24)), float(rng.uniform(0.22, 0.3)), float(rng.uniform(0.02, 0.04))
        b = box((w, d, t), (0.0, 0.0, z + t / 2))
        m.add(_rotated(b, rz=float(rng.uniform(-0.25, 0.25)), pivot=(0.0, 0.0, z)), cover)
        z += t
    return m


def cone_plant(rng: np.random.Generator) -> Model:
    """Square planter with a bush of cones and ellipsoids (COCO 'potted plant')."""
    m = Model()
    planter = m.add_material(_hsv_material(rng, sat=(0.0, 0.3), val=(0.3, 0.9), texel=(100.0, 180.0)))
    leaf = m.add_material(_hsv_material(rng, hue=float(rng.uniform(0.22, 0.38)), sat=(0.5, 0.9), val=(0.3, 0.7), texel=(250.0, 400.0)))
    s, ph = float(rng.uniform(0.24, 0.32)), float(rng.uniform(0.28, 0.4))
    m.add(box((s, s, ph), (0.0, 0.0, ph / 2)), planter)
    for _ in range(int(rng.integers(5, 9))):
        r, hgt = float(rng.uniform(0.05, 0.1)), float(rng.uniform(0.3, 0.6))
        cone = o3d.geometry.TriangleMesh.create_cone(r, hgt, resolution=10, split=1)
        cone.translate((float(rng.uniform(-s / 3, s / 3)), float(rng.uniform(-s / 3, s / 3)), ph))
        m.add(cone, leaf)
    return m


def bookcase(rng: np.random.Generator) -> Model:
    """Unlabelled low bookcase with coloured blocks (spines) on two shelves."""
    m = Model()
    wood = m.add_material(_hsv_material(rng, hue=0.08, sat=(0.2, 0.5), val=(0.4, 0.8), stripes=12.0))
    W = float(rng.uniform(0.8, 1.2))
    for z in (0.0, 0.45, 0.9):
        m.add(box((W, 0.3, 0.03), (0.0, 0.0, z + 0.015)), wood)
    for sx in (-1, 1):
        m.add(box((0.03, 0.3, 0.93), (sx * W / 2, 0.0, 0.465)), wood)
    for z in (0.03, 0.48):
        spines = m.add_material(_hsv_material(rng, sat=(0.5, 0.9), texel=(60.0, 100.0), stripes=float(rng.uniform(25, 40))))
        m.add(box((W - 0.08, 0.22, 0.3), (0.0, 0.0, z + 0.15)), spines)
    return m


# COCO class name -> model builder of this generator (names in detection.vocabulary.COCO80)
EVAL_OBJECT_BUILDERS = {
    "chair": office_chair,
    "dining table": desk,
    "tv": monitor,
    "laptop": wide_laptop,
    "keyboard": flat_keyboard,
    "mouse": computer_mouse,
    "cup": mug,
    "bottle": square_bottle,
    "book": book_stack,
    "potted plant": cone_plant,
}

EVAL_FURNITURE_BUILDERS = {"bookcase": bookcase}
