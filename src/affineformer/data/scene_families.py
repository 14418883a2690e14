"""Families of synthetic 3D scenes beyond the room of boxes (issue 18): clutter, streets and a
held-back plaza, rendered by the ray caster of :mod:`affineformer.data.synthetic`.

A family is a generator of scene geometry plus camera and lighting settings
(:class:`SceneFamily`, presets in :data:`FAMILIES`):

- ``room``: :func:`affineformer.data.synthetic.sample_scene` and
  :func:`~affineformer.data.synthetic.sample_cameras` unchanged (the stream every existing benchmark
  and weights file was made with; :func:`affineformer.data.synthetic.render_pair` keeps its random
  draws byte for byte).
- ``clutter``: a room with 10-24 smaller objects, a third of them raised off the ground (shelves,
  tables), so that most views see many occlusion boundaries.
- ``street``: open outdoor scene: a ground plane without walls, buildings (extruded rectangular
  footprints, facades textured at a few metres per tile) along both sides of a street and a few
  street objects; sky at infinity (no depth there); cameras at eye height on the street.
- ``plaza`` (held back, :attr:`SceneFamily.held_out`): buildings on a ring around an open square
  viewed from inside it. Training never renders it; the ``synthetic-plaza`` benchmark does, with the
  held-out textures.

The outdoor and clutter families orbit camera 1 about a target on a visible surface by up to
``orbit_deg[0] + orbit_deg[1] * difficulty`` degrees (60 at difficulty 1), roll it by up to
``roll_deg * difficulty`` and, with probability ``relight``, light the second view from another
direction (the surfaces' Lambertian shade changes, as between two times of day). A pair whose target
is hidden from either camera by another object is redrawn (up to :data:`MAX_TRIES` times).
World frame as in :mod:`affineformer.data.synthetic`: x right, y down, z forward, ground ``y = g``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .synthetic import Box, Scene, _inside_box, cast, intrinsics, look_at, surface_normals

#: Redraws of camera 1 (and of the target) before a family gives up on a large viewpoint change.
MAX_TRIES = 40
#: Ambient share of the Lambertian shade of the new families.
AMBIENT = 0.4
#: Outdoors, a target that falls on the ground is redrawn with this probability.
GROUND_TARGET_REDRAW = 0.75


@dataclass(frozen=True)
class SceneFamily:
    """Settings of one scene family (see the module docstring).

    ``layout``: "room" (the original generator), "clutter", "street" or "plaza". ``orbit_deg``:
    (base, span) of camera 1's orbit about the target in degrees. ``roll_deg``: largest roll of camera
    1 at difficulty 1. ``relight``: probability that view 1 is lit from another direction.
    ``held_out``: a benchmark-only family that training refuses.
    """

    name: str
    layout: str
    orbit_deg: tuple[float, float] = (5.0, 40.0)
    roll_deg: float = 15.0
    relight: float = 0.0
    held_out: bool = False


FAMILIES: dict[str, SceneFamily] = {
    f.name: f
    for f in (
        SceneFamily("room", "room"),
        SceneFamily("clutter", "clutter", orbit_deg=(5.0, 55.0), roll_deg=20.0, relight=0.5),
        SceneFamily("street", "street", orbit_deg=(5.0, 55.0), roll_deg=20.0, relight=0.5),
        SceneFamily("plaza", "plaza", orbit_deg=(5.0, 55.0), roll_deg=20.0, relight=0.5, held_out=True),
    )
}
#: Families training may draw (every family that is not held out).
TRAIN_FAMILIES = tuple(name for name, f in FAMILIES.items() if not f.held_out)


def family(name: str) -> SceneFamily:
    """The preset ``name`` of :data:`FAMILIES` (ValueError for unknown names)."""
    if name not in FAMILIES:
        raise ValueError(f"unknown scene family {name!r}; choose one of {', '.join(FAMILIES)}")
    return FAMILIES[name]


def lambert_shade(scene: Scene, plane_normals: np.ndarray, to_light: np.ndarray) -> np.ndarray:
    """``(S,)`` shade of every surface: ``AMBIENT + (1 - AMBIENT) max(0, n . l)`` with ``n`` the
    surface's outward normal (``plane_normals`` ``(P, 3)`` for the planes, the faces' own for boxes) and
    ``l`` the unit direction towards the light ``to_light`` ``(3,)``."""
    normals = surface_normals(scene)
    normals[: len(scene.plane_axis)] = plane_normals
    return AMBIENT + (1.0 - AMBIENT) * np.clip(normals @ to_light, 0.0, 1.0)


def random_light(rng: np.random.Generator) -> np.ndarray:
    """A unit direction towards a light above the horizon (up is -y), elevation 20-75 degrees."""
    az, el = rng.uniform(0.0, 2 * math.pi), math.radians(rng.uniform(20.0, 75.0))
    return np.array([math.cos(el) * math.cos(az), -math.sin(el), math.cos(el) * math.sin(az)])


def _textured(
    rng: np.random.Generator,
    n_keys: int,
    plane_axis: np.ndarray,
    plane_coord: np.ndarray,
    boxes: list[Box],
    plane_period: tuple[float, float],
    box_period: tuple[float, float],
    ground: float,
) -> tuple[Scene, list[int]]:
    """A scene of the given geometry with one random texture per plane and per box (shared by its
    faces with distinct offsets), periods in metres per tile drawn from the two ranges; shade 1
    (set by :func:`lambert_shade`). Returns the scene and the used texture keys."""
    n_planes = len(plane_axis)
    owner = list(range(n_planes)) + [n_planes + b for b in range(len(boxes)) for _ in range(6)]
    key_of_owner = rng.integers(0, n_keys, n_planes + len(boxes))
    used: list[int] = []
    for k in key_of_owner:
        if int(k) not in used:
            used.append(int(k))
    texture = np.asarray([used.index(int(key_of_owner[o])) for o in owner], dtype=np.int64)
    period = np.concatenate([
        rng.uniform(*plane_period, n_planes), np.repeat(rng.uniform(*box_period, len(boxes)), 6)
    ])
    offset = rng.uniform(0.0, 10.0, (len(owner), 2))
    sky = (float(rng.uniform(0.6, 0.95)), float(rng.uniform(0.4, 0.8)))
    scene = Scene(plane_axis, plane_coord, tuple(boxes), texture, period, offset, np.ones(len(owner)), sky,
                  float(ground))
    return scene, used


def _room_planes(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Ground, back wall and side walls of a room: axes, coordinates, inward normals, ground y."""
    g = rng.uniform(1.2, 2.0)
    zb = rng.uniform(8.0, 14.0)
    xl, xr = rng.uniform(4.5, 8.0, 2)
    normals = np.array([[0, -1.0, 0], [0, 0, -1.0], [1.0, 0, 0], [-1.0, 0, 0]])
    return np.array([1, 2, 0, 0]), np.array([g, zb, -xl, xr]), normals, float(g)


def sample_clutter(rng: np.random.Generator, n_keys: int) -> tuple[Scene, list[int], np.ndarray]:
    """A room with 10-24 objects of 0.15-0.6 m half size, a third raised 0.4-1.5 m off the ground.
    Returns the scene, the used texture keys and the planes' inward normals."""
    axis, coord, normals, g = _room_planes(rng)
    xl, xr, zb = -coord[2], coord[3], coord[1]
    boxes = []
    for _ in range(int(rng.integers(10, 25))):
        half = rng.uniform(0.15, 0.6, 3)
        lift = rng.uniform(0.4, 1.5) if rng.random() < 1 / 3 else 0.0
        center = np.array([rng.uniform(-xl + 0.6, xr - 0.6), g - half[1] - lift, rng.uniform(1.5, zb - 0.6)])
        boxes.append(Box(center, half, float(rng.uniform(0.0, math.pi / 2))))
    scene, used = _textured(rng, n_keys, axis, coord, boxes, (1.5, 4.0), (0.3, 1.0), g)
    return scene, used, normals


def _building(rng: np.random.Generator, g: float, x: float, z: float, yaw: float) -> Box:
    """A building of footprint half sizes 2.5-9 m (x) by 3-10 m (z) and height 4-24 m at (x, z)."""
    half = np.array([rng.uniform(2.5, 9.0), rng.uniform(2.0, 12.0), rng.uniform(3.0, 10.0)])
    return Box(np.array([x, g - half[1], z]), half, yaw)


def sample_street(rng: np.random.Generator, n_keys: int) -> tuple[Scene, list[int], np.ndarray]:
    """A street of width 10-24 m along z with 6-14 buildings on both sides (0-8 degrees off the street
    line, set back up to 3 m) from 4 m to 90 m ahead, and 2-6 street objects (0.5-1.2 m half size) on
    it. Only the ground is a plane. Returns the scene, the used keys and the ground's normal."""
    g = rng.uniform(1.3, 1.9)  # eye height above the ground
    half_w = rng.uniform(5.0, 12.0)
    boxes = []
    for _ in range(int(rng.integers(6, 15))):
        side = rng.choice([-1.0, 1.0])
        b = _building(rng, g, 0.0, rng.uniform(4.0, 90.0), math.radians(rng.uniform(-8.0, 8.0)))
        x = side * (half_w + b.half[0] + rng.uniform(0.0, 3.0))
        boxes.append(Box(np.array([x, b.center[1], b.center[2]]), b.half, b.yaw))
    for _ in range(int(rng.integers(2, 7))):
        half = np.array([rng.uniform(0.5, 1.2), rng.uniform(0.4, 0.9), rng.uniform(0.6, 2.2)])
        center = np.array([rng.uniform(-half_w + 1.5, half_w - 1.5), g - half[1], rng.uniform(6.0, 40.0)])
        boxes.append(Box(center, half, float(rng.uniform(-0.3, 0.3))))
    scene, used = _textured(rng, n_keys, np.array([1]), np.array([g]), boxes, (2.0, 6.0), (2.0, 8.0), g)
    return scene, used, np.array([[0, -1.0, 0]])


def sample_plaza(rng: np.random.Generator, n_keys: int) -> tuple[Scene, list[int], np.ndarray]:
    """An open square of radius 14-30 m with 7-12 buildings on a ring around it, each turned to face
    the centre, and 0-4 objects in the square. The cameras stand inside (the held-back family)."""
    g = rng.uniform(1.3, 1.9)
    radius = rng.uniform(14.0, 30.0)
    n = int(rng.integers(7, 13))
    boxes = []
    for k in range(n):
        ang = 2 * math.pi * (k + rng.uniform(-0.3, 0.3)) / n
        b = _building(rng, g, 0.0, 0.0, 0.0)
        r = radius + b.half[2] + rng.uniform(0.0, 4.0)
        centre = np.array([r * math.sin(ang), b.center[1], r * math.cos(ang)])
        boxes.append(Box(centre, b.half, float(ang)))  # local z points away from the centre
    for _ in range(int(rng.integers(0, 5))):
        half = np.array([rng.uniform(0.4, 1.5), rng.uniform(0.3, 2.0), rng.uniform(0.4, 1.5)])
        a = rng.uniform(0, 2 * math.pi)
        p = rng.uniform(0.3, 0.7) * radius * np.array([math.sin(a), math.cos(a)])
        boxes.append(Box(np.array([p[0], g - half[1], p[1]]), half, float(rng.uniform(0, math.pi / 2))))
    scene, used = _textured(rng, n_keys, np.array([1]), np.array([g]), boxes, (2.0, 6.0), (2.0, 8.0), g)
    return scene, used, np.array([[0, -1.0, 0]])


SAMPLERS = {"clutter": sample_clutter, "street": sample_street, "plaza": sample_plaza}


def fam_outdoor(layout: str) -> bool:
    """Whether ``layout`` is an open outdoor scene (a ground plane and sky, no walls)."""
    return layout in ("street", "plaza")


def _camera_ok(scene: Scene, c: np.ndarray, layout: str) -> bool:
    """Above the ground by 0.3 m, outside every object by 0.5 m and, in a room, inside its walls."""
    if not c[1] < scene.ground - 0.3 or any(_inside_box(c, b, 0.5) for b in scene.boxes):
        return False
    if layout in ("room", "clutter"):
        xl, xr, zb = -scene.plane_coord[2], scene.plane_coord[3], scene.plane_coord[1]
        return -xl + 0.5 < c[0] < xr - 0.5 and c[2] < zb - 0.3
    return True


def _sees(scene: Scene, c: np.ndarray, target: np.ndarray) -> bool:
    """Whether the segment from camera centre ``c`` to ``target`` is free (the target is visible)."""
    d = target - c
    t, _, _ = cast(scene, c, d[:, None])
    return bool(t[0] > 1.0 - 1e-3)


def _first_camera(rng: np.random.Generator, scene: Scene, layout: str) -> tuple[np.ndarray, np.ndarray]:
    """Camera 0's centre and a target on a surface it sees (a ray from it, cast into the scene)."""
    g = scene.ground
    for _ in range(MAX_TRIES):
        if layout in ("room", "clutter"):
            c0 = np.array([rng.uniform(-1.0, 1.0), g - rng.uniform(1.0, 1.8), rng.uniform(0.0, 1.0)])
            yaw, pitch = rng.uniform(-0.5, 0.5), rng.uniform(0.05, 0.35)
        elif layout == "street":
            half_w = min(abs(b.center[0]) - b.half[0] for b in scene.boxes if b.half[0] >= 2.5)
            c0 = np.array([rng.uniform(-0.6, 0.6) * half_w, g - rng.uniform(1.2, 2.0), rng.uniform(-5, 10)])
            yaw, pitch = rng.uniform(-1.1, 1.1), rng.uniform(-0.35, 0.15)
        else:  # plaza: anywhere in the inner half of the square, looking any way
            inner = min(np.hypot(b.center[0], b.center[2]) for b in scene.boxes if b.half[0] >= 2.5)
            a, r = rng.uniform(0, 2 * math.pi), rng.uniform(0.0, 0.5) * inner
            c0 = np.array([r * math.sin(a), g - rng.uniform(1.2, 2.0), r * math.cos(a)])
            yaw, pitch = rng.uniform(-math.pi, math.pi), rng.uniform(-0.35, 0.15)
        if not _camera_ok(scene, c0, layout):
            continue
        d = np.array([math.sin(yaw) * math.cos(pitch), math.sin(pitch), math.cos(yaw) * math.cos(pitch)])
        t, surf, _ = cast(scene, c0, d[:, None])
        outdoor_ground = fam_outdoor(layout) and 0 <= surf[0] < len(scene.plane_axis)
        if outdoor_ground and rng.random() < GROUND_TARGET_REDRAW:
            continue  # outdoors, most targets are on buildings and objects, not on the ground
        if surf[0] >= 0 and 2.0 < t[0] < 60.0:
            return c0, c0 + t[0] * d
    return np.array([0.0, g - 1.5, 0.0]), np.array([0.0, g, 6.0])  # the ground ahead


def sample_family_cameras(
    rng: np.random.Generator, scene: Scene, fam: SceneFamily, width: int, height: int, difficulty: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Two cameras (K0, T0, K1, T1; world-to-camera) of family ``fam`` looking at a common visible
    target: camera 1 orbits it by ``orbit_deg[0] + orbit_deg[1] * difficulty`` degrees (random sign)
    with elevation change up to ``15 * difficulty`` degrees, distance ratio up to
    ``exp(+-0.5 * difficulty)``, roll up to ``roll_deg * difficulty`` and zoom up to
    ``exp(+-0.3 * difficulty)``; the orbit shrinks when camera 1 would collide or not see the target."""
    fov = math.radians(rng.uniform(50.0, 75.0))
    f0 = width / (2 * math.tan(fov / 2))
    c0, target = _first_camera(rng, scene, fam.layout)
    T0 = look_at(c0, target, math.radians(rng.uniform(-5, 5)))
    c1 = c0 + np.array([0.3, 0.0, 0.0])
    for attempt in range(MAX_TRIES):
        dd = difficulty * (1.0 - attempt / MAX_TRIES)
        yaw = math.radians(fam.orbit_deg[0] + fam.orbit_deg[1] * dd) * rng.choice([-1.0, 1.0])
        elev = math.radians(15.0 * dd * rng.uniform(-1, 1))
        dist = math.exp(0.5 * dd * rng.uniform(-1, 1))
        v = c0 - target
        cy, sy = math.cos(yaw), math.sin(yaw)
        v = np.array([cy * v[0] + sy * v[2], v[1], -sy * v[0] + cy * v[2]])
        horiz = max(math.hypot(v[0], v[2]), 1e-6)
        ang = math.atan2(-v[1], horiz) + elev
        r = np.linalg.norm(v) * dist
        ca = math.cos(ang)
        cand = target + r * np.array([v[0] / horiz * ca, -math.sin(ang), v[2] / horiz * ca])
        if _camera_ok(scene, cand, fam.layout) and _sees(scene, cand, target):
            c1 = cand
            break
    aim = target + rng.normal(0.0, 0.02 * np.linalg.norm(target - c1) * difficulty, 3)
    T1 = look_at(c1, aim, math.radians(rng.uniform(-1, 1) * fam.roll_deg * difficulty))
    f1 = f0 * math.exp(0.3 * difficulty * rng.uniform(-1, 1))
    return intrinsics(f0, width, height), T0, intrinsics(f1, width, height), T1


def sample_family_scene(
    rng: np.random.Generator, fam: SceneFamily, n_keys: int
) -> tuple[Scene, list[int], Scene]:
    """Geometry, texture keys and lighting of family ``fam`` (not "room"): the scene of view 0 and the
    scene of view 1 (the same, or relit from another direction with probability ``fam.relight``)."""
    scene, used, plane_normals = SAMPLERS[fam.layout](rng, n_keys)
    light0, other = random_light(rng), random_light(rng)  # both drawn: relighting changes no geometry
    light1 = other if rng.random() < fam.relight else light0

    scene0 = replace(scene, shade=lambert_shade(scene, plane_normals, light0))
    scene1 = replace(scene, shade=lambert_shade(scene, plane_normals, light1))
    return scene0, used, scene1
