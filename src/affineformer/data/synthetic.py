"""Synthetic 3D scenes with exact depth and poses, rendered on the fly by vectorised ray casting.

A scene is a room-like set of axis-aligned planes (ground, back wall, two side walls) and a few
boxes standing on the ground at different depths (so views have occlusions), each surface
textured (:mod:`affineformer.data.textures`) and given a constant Lambertian shade. World
coordinates follow the camera convention: x right, y down, z forward; the ground is ``y = g > 0``.
Rays that hit nothing see a smooth sky (depth 0 = unknown).

Two pinhole cameras look at a common target; camera 1 orbits the target away from camera 0 by an
angle ``5 + 40 * difficulty`` degrees (plus elevation, distance, roll and zoom changes that grow
with ``difficulty`` in [0, 1]). Depth is the camera z of the first hit at each pixel centre;
colour is the mean of ``supersample**2`` rays per pixel with trilinear mip-mapped texture lookup.

Everything is determined by ``(seed, index)`` (:func:`render_pair`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from torch.utils.data import Dataset

from ..errors import UserError
from .augment import PhotometricConfig, photometric_augment, resolve_photometric
from .common import depth_sample
from .textures import TextureAtlas, TextureSource

# For a surface whose normal is along axis a, its (u, v) coordinates are these two world/local axes.
_UV_AXES = np.array([[2, 1], [0, 2], [0, 1]])
_EPS = 1e-6


@dataclass(frozen=True)
class Box:
    """Box of half sizes ``half`` (local x, y, z), centred at ``center``, rotated by ``yaw`` about y."""

    center: np.ndarray
    half: np.ndarray
    yaw: float

    @property
    def rotation(self) -> np.ndarray:
        """Local -> world rotation ``(3, 3)``."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True)
class Scene:
    """Planes ``X[plane_axis[p]] = plane_coord[p]`` and boxes; per-surface appearance.

    Surface ids: plane ``p`` is ``p``; face ``2 * a + side`` (side 1 = positive local axis ``a``) of
    box ``b`` is ``P + 6 * b + 2 * a + side``. Per surface ``s``: ``texture[s]`` (index into the
    atlas), ``period[s]`` (metres per texture tile), ``offset[s]`` ``(2,)`` metres added to (u, v),
    ``shade[s]`` multiplier. ``sky`` = (horizon, zenith) brightness.
    """

    plane_axis: np.ndarray
    plane_coord: np.ndarray
    boxes: tuple[Box, ...]
    texture: np.ndarray
    period: np.ndarray
    offset: np.ndarray
    shade: np.ndarray
    sky: tuple[float, float] = (0.8, 0.55)
    ground: float = field(default=1.5)

    @property
    def n_surfaces(self) -> int:
        return len(self.plane_axis) + 6 * len(self.boxes)


def look_at(center: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """World-to-camera ``(4, 4)`` of a camera at ``center`` looking at ``target`` (y down, roll in rad)."""
    z = target - center
    z = z / np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    c, s = math.cos(roll), math.sin(roll)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ center
    return T


def intrinsics(f: float, width: int, height: int) -> np.ndarray:
    """Pinhole K with focal ``f`` pixels and the principal point at the image centre."""
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def pixel_rays(K: np.ndarray, T_w2c: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera centre ``(3,)`` and world ray directions ``(3, N)`` (component-major) through pixels
    ``pts`` ``(N, 2)``, scaled so that the ray parameter equals the camera depth z."""
    R, t = T_w2c[:3, :3], T_w2c[:3, 3]
    Ki = np.linalg.inv(K)
    u, v = pts[:, 0], pts[:, 1]
    d_cam = [Ki[i, 0] * u + Ki[i, 1] * v + Ki[i, 2] for i in range(3)]
    dirs = np.stack([R[0, i] * d_cam[0] + R[1, i] * d_cam[1] + R[2, i] * d_cam[2] for i in range(3)])
    return -R.T @ t, dirs


def cast(scene: Scene, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest hit of rays ``origin + t * dirs`` (``dirs`` ``(3, N)``).

    Returns:
        t ``(N,)`` (inf where nothing is hit), surface id ``(N,)`` int64 (-1: none),
        uv ``(N, 2)`` surface coordinates in metres (before the surface's texture offset).
    """
    n = dirs.shape[1]
    n_planes, n_boxes = len(scene.plane_axis), len(scene.boxes)
    ts = np.full((n_planes + n_boxes, n), np.inf)
    faces = np.zeros((n_boxes, n), dtype=np.int64)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = 1.0 / dirs
        for p, (a, c) in enumerate(zip(scene.plane_axis, scene.plane_coord, strict=True)):
            t = (c - origin[a]) * inv[a]
            ts[p] = np.where(t > _EPS, t, np.inf)
        for b, box in enumerate(scene.boxes):
            R = box.rotation
            o = R.T @ (origin - box.center)
            # local direction = R^T d (the yaw about y keeps the y component)
            d = (R[0, 0] * dirs[0] + R[2, 0] * dirs[2], dirs[1], R[0, 2] * dirs[0] + R[2, 2] * dirs[2])
            tnear = np.full(n, -np.inf)
            tfar = np.full(n, np.inf)
            face = faces[b]
            for a in range(3):
                ia = inv[1] if a == 1 else 1.0 / d[a]
                t1 = (-box.half[a] - o[a]) * ia
                t2 = (box.half[a] - o[a]) * ia
                lo = np.minimum(t1, t2)
                better = lo > tnear
                np.maximum(tnear, lo, out=tnear)
                face[better] = 2 * a + (t1 > t2)[better]  # entering through the +a face when t1 > t2
                np.minimum(tfar, np.maximum(t1, t2), out=tfar)
            ts[n_planes + b] = np.where((tnear <= tfar) & (tnear > _EPS), tnear, np.inf)
    k = ts.argmin(axis=0)
    t_best = np.take_along_axis(ts, k[None], axis=0)[0]
    hit = np.isfinite(t_best)
    surf = np.where(hit, k, -1)
    X = [origin[i] + np.where(hit, t_best, 0.0) * dirs[i] for i in range(3)]
    uv = np.zeros((n, 2))
    is_plane = hit & (k < n_planes)
    if is_plane.any():
        pa = scene.plane_axis[k[is_plane]]
        Xp = np.stack([X[i][is_plane] for i in range(3)], axis=1)
        uv[is_plane] = np.take_along_axis(Xp, _UV_AXES[pa], axis=1)
    is_box = hit & (k >= n_planes)
    if is_box.any():
        bi = k[is_box] - n_planes
        centers = np.stack([b.center for b in scene.boxes])[bi]
        yaw = np.array([b.yaw for b in scene.boxes])[bi]
        c, s = np.cos(yaw), np.sin(yaw)
        dx, dy, dz = X[0][is_box] - centers[:, 0], X[1][is_box] - centers[:, 1], X[2][is_box] - centers[:, 2]
        Xl = np.stack([c * dx - s * dz, dy, s * dx + c * dz], axis=1)
        face = faces[bi, np.nonzero(is_box)[0]]
        uv[is_box] = np.take_along_axis(Xl, _UV_AXES[face // 2], axis=1)
        surf[is_box] = n_planes + 6 * bi + face
    return t_best, surf, uv


def surface_normals(scene: Scene) -> np.ndarray:
    """``(S, 3)`` unit normals in world coordinates (sign irrelevant for shading lookups)."""
    normals = [np.eye(3)[a] for a in scene.plane_axis]
    for box in scene.boxes:
        R = box.rotation
        for a in range(3):
            normals += [-R[:, a], R[:, a]]
    return np.asarray(normals)


def cast_pixels(scene: Scene, K: np.ndarray, T_w2c: np.ndarray, pts: np.ndarray) -> dict[str, np.ndarray]:
    """Exact first hits through pixel positions ``pts`` ``(N, 2)`` (sub-pixel allowed).

    Returns dict: ``depth`` ``(N,)`` camera z (0 where nothing is hit), ``surface`` ``(N,)`` int64
    (-1: sky), ``uv`` ``(N, 2)`` metres on that surface.
    """
    origin, dirs = pixel_rays(K, T_w2c, np.asarray(pts, dtype=np.float64).reshape(-1, 2))
    t, surf, uv = cast(scene, origin, dirs)
    return {"depth": np.where(np.isfinite(t), t, 0.0), "surface": surf, "uv": uv}


def transfer_pixels(
    scene: Scene, K: np.ndarray, T_src: np.ndarray, T_dst: np.ndarray, pts: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact correspondences: the first surface hit through pixel positions ``pts`` ``(N, 2)`` of the
    camera ``T_src`` (world-to-camera ``(4, 4)``, intrinsics ``K``), projected into ``T_dst``.

    Returns:
        on: ``(N,)`` bool, a surface is hit (False: sky; its other entries are meaningless).
        uv: ``(N, 2)`` pixel positions in the destination camera (occlusion not checked).
        z: ``(N,)`` depth in the destination camera.
    """
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    depth = cast_pixels(scene, K, T_src, pts)["depth"]
    on = depth > 0
    Xc = np.linalg.inv(K) @ np.c_[pts, np.ones(len(pts))].T * depth
    Xh = np.r_[T_src[:3, :3].T @ (Xc - T_src[:3, 3:]), np.ones((1, len(pts)))]
    q = K @ T_dst[:3] @ Xh
    z = (T_dst[:3] @ Xh)[2]
    uv = (q[:2] / np.where(on, q[2], 1.0)).T
    return on, uv, z


def _shade_rays(
    scene: Scene,
    atlas: TextureAtlas,
    normals: np.ndarray,
    dirs: np.ndarray,
    t: np.ndarray,
    surf: np.ndarray,
    uv: np.ndarray,
    focal: float,
) -> np.ndarray:
    """Intensity ``(N,)`` of each ray (``dirs`` ``(3, N)``): textured, shaded surface or sky."""
    norm = np.sqrt(dirs[0] ** 2 + dirs[1] ** 2 + dirs[2] ** 2)
    sky = surf < 0
    s = np.where(sky, 0, surf)
    tex = scene.texture[s]
    scale = atlas.side[tex, 0] / scene.period[s]
    x = (uv[:, 0] + scene.offset[s, 0]) * scale
    y = (uv[:, 1] + scene.offset[s, 1]) * scale
    nrm = normals[s]
    cos = np.abs(nrm[:, 0] * dirs[0] + nrm[:, 1] * dirs[1] + nrm[:, 2] * dirs[2]) / norm
    # metres per pixel on the surface along its most stretched axis (no aliasing at grazing angles)
    footprint = np.where(sky, 0.0, t) / focal / np.maximum(cos, 0.05)
    level = np.log2(np.maximum(footprint * scale, 1.0))
    out = atlas.sample(tex, x, y, level) * scene.shade[s]
    elev = np.clip(-dirs[1] / norm, 0.0, 1.0)  # up is -y
    return np.where(sky, scene.sky[0] + (scene.sky[1] - scene.sky[0]) * elev, out).astype(np.float32)


def _edge_pixels(surface: np.ndarray) -> np.ndarray:
    """``(H, W)`` bool: pixels whose 4-neighbourhood shows another surface (geometric edges)."""
    e = np.zeros(surface.shape, dtype=bool)
    dx = surface[:, 1:] != surface[:, :-1]
    dy = surface[1:, :] != surface[:-1, :]
    e[:, 1:] |= dx
    e[:, :-1] |= dx
    e[1:, :] |= dy
    e[:-1, :] |= dy
    return e


def render_view(
    scene: Scene,
    atlas: TextureAtlas,
    K: np.ndarray,
    T_w2c: np.ndarray,
    width: int,
    height: int,
    supersample: int = 2,
) -> dict[str, np.ndarray]:
    """Render one view.

    Depth, surface id and uv come from the ray through each pixel centre. Colour: one mip-mapped
    texture lookup per pixel, except at geometric edges (a 4-neighbour sees another surface) where
    ``supersample**2`` rays are averaged (adaptive anti-aliasing).

    Returns dict: ``image`` ``(H, W)`` float32 in [0, 1], ``depth`` ``(H, W)`` float32 (pixel-centre
    camera z, 0 = sky), ``surface`` ``(H, W)`` int64, ``uv`` ``(H, W, 2)`` float32 (pixel centres).
    """
    normals = surface_normals(scene)
    focal = float(math.sqrt(K[0, 0] * K[1, 1]))
    ys, xs = np.meshgrid(
        np.arange(height, dtype=np.float64), np.arange(width, dtype=np.float64), indexing="ij"
    )
    centres = np.stack([xs.ravel(), ys.ravel()], axis=1)
    origin, dirs = pixel_rays(K, T_w2c, centres)
    t, surf, uv = cast(scene, origin, dirs)
    img = _shade_rays(scene, atlas, normals, dirs, t, surf, uv, focal)
    if supersample > 1:
        edge = np.nonzero(_edge_pixels(surf.reshape(height, width)).ravel())[0]
        if len(edge):
            offs = (np.arange(supersample) + 0.5) / supersample - 0.5
            sub = np.stack(np.meshgrid(offs, offs, indexing="ij"), axis=-1).reshape(-1, 2)[:, ::-1]  # (x, y)
            pts = (centres[edge][None, :, :] + sub[:, None, :]).reshape(-1, 2)
            o2, d2 = pixel_rays(K, T_w2c, pts)
            t2, s2, uv2 = cast(scene, o2, d2)
            img[edge] = (
                _shade_rays(scene, atlas, normals, d2, t2, s2, uv2, focal).reshape(len(sub), -1).mean(0)
            )
    depth = np.where(np.isfinite(t), t, 0.0)
    return {
        "image": np.clip(img, 0.0, 1.0).reshape(height, width).astype(np.float32),
        "depth": depth.reshape(height, width).astype(np.float32),
        "surface": surf.reshape(height, width),
        "uv": uv.reshape(height, width, 2).astype(np.float32),
    }


def _inside_box(p: np.ndarray, box: Box, margin: float) -> bool:
    q = box.rotation.T @ (p - box.center)
    return bool((np.abs(q) < box.half + margin).all())


def sample_scene(rng: np.random.Generator, texture_keys: list[str]) -> tuple[Scene, list[int]]:
    """Random room with 3-6 boxes. ``texture_keys`` are the candidate textures; returns the scene and,
    per surface, which key (index into ``texture_keys``) it uses (``scene.texture`` holds atlas
    indices = positions in the returned list of used keys)."""
    g = rng.uniform(1.2, 2.0)  # ground below the cameras (y down)
    zb = rng.uniform(8.0, 14.0)
    xl, xr = rng.uniform(4.5, 8.0, 2)
    plane_axis = np.array([1, 2, 0, 0])
    plane_coord = np.array([g, zb, -xl, xr])
    boxes = []
    for _ in range(int(rng.integers(3, 7))):
        half = np.array([rng.uniform(0.25, 1.0), rng.uniform(0.25, 1.3), rng.uniform(0.25, 1.0)])
        center = np.array([rng.uniform(-xl + 1.0, xr - 1.0), g - half[1], rng.uniform(2.5, zb - 1.0)])
        boxes.append(Box(center, half, float(rng.uniform(0.0, math.pi / 2))))
    n_surf = len(plane_axis) + 6 * len(boxes)
    # one texture per plane, one per box (shared by its faces, with distinct offsets)
    owner = list(range(len(plane_axis))) + [len(plane_axis) + b for b in range(len(boxes)) for _ in range(6)]
    n_owner = len(plane_axis) + len(boxes)
    key_of_owner = rng.integers(0, len(texture_keys), n_owner)
    used, tex_of_owner = [], []
    for k in key_of_owner:
        if int(k) not in used:
            used.append(int(k))
        tex_of_owner.append(used.index(int(k)))
    texture = np.asarray([tex_of_owner[o] for o in owner], dtype=np.int64)
    period = np.empty(n_surf)
    period[: len(plane_axis)] = rng.uniform(1.5, 4.0, len(plane_axis))
    period[len(plane_axis) :] = np.repeat(rng.uniform(0.5, 1.5, len(boxes)), 6)
    offset = rng.uniform(0.0, 10.0, (n_surf, 2))
    light = np.array([rng.uniform(-0.6, 0.6), -1.0, rng.uniform(-0.8, -0.2)])
    light /= np.linalg.norm(light)
    scene = Scene(
        plane_axis,
        plane_coord,
        tuple(boxes),
        texture,
        period,
        offset,
        np.ones(n_surf),
        (float(rng.uniform(0.6, 0.95)), float(rng.uniform(0.4, 0.8))),
        float(g),
    )
    # Lambertian shade with normals facing the room interior / out of the boxes.
    normals = surface_normals(scene)
    interior = np.array([[0, -1.0, 0], [0, 0, -1.0], [1.0, 0, 0], [-1.0, 0, 0]])
    normals[: len(plane_axis)] = interior
    shade = 0.45 + 0.55 * np.clip(-(normals @ light), 0.0, 1.0)
    scene = Scene(plane_axis, plane_coord, tuple(boxes), texture, period, offset, shade, scene.sky, float(g))
    return scene, used


def _camera_ok(scene: Scene, c: np.ndarray) -> bool:
    xl, xr = -scene.plane_coord[2], scene.plane_coord[3]
    if not (-xl + 0.5 < c[0] < xr - 0.5 and c[1] < scene.ground - 0.3 and 0.3 < scene.plane_coord[1] - c[2]):
        return False
    return not any(_inside_box(c, b, 0.5) for b in scene.boxes)


def sample_cameras(
    rng: np.random.Generator, scene: Scene, width: int, height: int, difficulty: float, max_tries: int = 50
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Two cameras (K0, T0, K1, T1; world-to-camera) looking at a common target.

    Camera 1 orbits the target by ``5 + 40 * difficulty`` degrees (random sign), with elevation
    change up to ``15 * difficulty`` degrees, distance ratio up to ``exp(+-0.4 * difficulty)``,
    roll up to ``15 * difficulty`` degrees and zoom up to ``exp(+-0.25 * difficulty)``.
    """
    g = scene.ground
    fov = math.radians(rng.uniform(50.0, 70.0))
    f0 = width / (2 * math.tan(fov / 2))
    target = np.array([rng.uniform(-1.0, 1.0), g - rng.uniform(0.3, 1.5), rng.uniform(4.0, 8.0)])
    c0 = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3), 0.0])
    T0 = look_at(c0, target, math.radians(rng.uniform(-5, 5)))
    for attempt in range(max_tries):
        dd = difficulty * (1.0 - attempt / max_tries)  # relax towards small changes if cameras collide
        yaw = math.radians(5.0 + 40.0 * dd) * rng.choice([-1.0, 1.0])
        elev = math.radians(15.0 * dd * rng.uniform(-1, 1))
        dist = math.exp(0.4 * dd * rng.uniform(-1, 1))
        v = c0 - target
        cy, sy = math.cos(yaw), math.sin(yaw)
        v = np.array([cy * v[0] + sy * v[2], v[1], -sy * v[0] + cy * v[2]])
        horiz = math.hypot(v[0], v[2])
        ang = math.atan2(-v[1], horiz) + elev  # elevation above the target (up is -y)
        r = np.linalg.norm(v) * dist
        v = np.array([v[0] / horiz * r * math.cos(ang), -r * math.sin(ang), v[2] / horiz * r * math.cos(ang)])
        c1 = target + v
        if _camera_ok(scene, c1):
            break
    else:
        c1 = c0 + np.array([0.2, 0.0, 0.0])
    aim = target + rng.normal(0.0, 0.3 * difficulty, 3)
    T1 = look_at(c1, aim, math.radians(rng.uniform(-15, 15) * difficulty))
    f1 = f0 * math.exp(0.25 * difficulty * rng.uniform(-1, 1))
    return intrinsics(f0, width, height), T0, intrinsics(f1, width, height), T1


def _clear_boxes(scene: Scene, centres: list[np.ndarray], margin: float = 1.0) -> Scene:
    """Drop boxes that contain or nearly touch (``margin`` metres) a camera centre."""
    keep = [i for i, b in enumerate(scene.boxes) if not any(_inside_box(c, b, margin) for c in centres)]
    if len(keep) == len(scene.boxes):
        return scene
    n_p = len(scene.plane_axis)
    idx = list(range(n_p)) + [n_p + 6 * i + f for i in keep for f in range(6)]
    return Scene(
        scene.plane_axis,
        scene.plane_coord,
        tuple(scene.boxes[i] for i in keep),
        scene.texture[idx],
        scene.period[idx],
        scene.offset[idx],
        scene.shade[idx],
        scene.sky,
        scene.ground,
    )


def render_pair(
    seed: int,
    index: int = 0,
    width: int = 320,
    height: int = 240,
    difficulty: float | tuple[float, float] = 0.5,
    textures: TextureSource | None = None,
    supersample: int = 2,
    photometric: PhotometricConfig | None = None,
    debug: bool = False,
    family: str = "room",
) -> dict:
    """Render pair ``index`` of the synthetic scene stream ``seed`` -> depth-path sample dict.

    Args:
        seed, index: determine everything (scene, cameras, textures, augmentation).
        width, height: image size.
        difficulty: viewpoint change in [0, 1], or a (min, max) range drawn uniformly.
        textures: texture source (default: procedural textures of the "val" split, the held-out
            ones, as suits benchmarks).
        supersample: rays per pixel per axis for the colour (depth is at the pixel centre).
        photometric: independent photometric augmentation of each view (None: off).
        debug: also return ``scene``, ``surface0/1`` ``(H, W)`` int64 and ``uv0/1`` ``(H, W, 2)``.
        family: scene family of :mod:`affineformer.data.scene_families` ("room", the original
            generator, draws exactly what it drew before families existed).
    Returns:
        the sample dict of ``docs/conventions.md`` (``dataset_name`` "synthetic", scale 1).
    """
    rng = np.random.default_rng([int(seed), int(index)])
    if not isinstance(difficulty, int | float):
        difficulty = float(rng.uniform(difficulty[0], difficulty[1]))
    if not 0.0 <= difficulty <= 1.0:
        raise UserError(f"difficulty must lie in [0, 1], got {difficulty}")
    from .scene_families import family as family_preset
    from .scene_families import sample_family_cameras, sample_family_scene

    try:
        fam = family_preset(family)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    textures = textures or TextureSource(split="val")
    keys = textures.draw_keys(rng, 12)
    if fam.layout == "room":
        scene, used = sample_scene(rng, keys)
        K0, T0, K1, T1 = sample_cameras(rng, scene, width, height, float(difficulty))
        scene = _clear_boxes(scene, [-T0[:3, :3].T @ T0[:3, 3], -T1[:3, :3].T @ T1[:3, 3]])
        scene1 = scene
    else:
        scene, used, scene1 = sample_family_scene(rng, fam, len(keys))
        K0, T0, K1, T1 = sample_family_cameras(rng, scene, fam, width, height, float(difficulty))
    atlas = TextureAtlas.build([textures.get(keys[k]) for k in used])
    v0 = render_view(scene, atlas, K0, T0, width, height, supersample)
    v1 = render_view(scene1, atlas, K1, T1, width, height, supersample)
    img0, img1 = v0["image"], v1["image"]
    if photometric is not None:
        aug = np.random.default_rng([int(seed), int(index), 1])
        img0, img1 = photometric_augment(img0, aug, photometric), photometric_augment(img1, aug, photometric)
    mask = np.ones((height, width), dtype=bool)
    stream = f"synthetic/{seed}" if family == "room" else f"synthetic-{family}/{seed}"
    names = (f"{stream}/{index}/0", f"{stream}/{index}/1")
    sample = depth_sample(
        "synthetic",
        names,
        (img0, img1),
        (mask, mask),
        (v0["depth"], v1["depth"]),
        (K0, K1),
        T1 @ np.linalg.inv(T0),
        ((1.0, 1.0), (1.0, 1.0)),
    )
    if debug:
        sample.update(
            scene=scene,
            T0=T0,
            T1=T1,
            surface0=v0["surface"],
            surface1=v1["surface"],
            uv0=v0["uv"],
            uv1=v1["uv"],
        )
    return sample


class SyntheticSceneDataset(Dataset):
    """On-the-fly synthetic scene pairs; item ``i`` is ``render_pair(seed, i, ...)``.

    Args:
        length: items per epoch.
        seed: scene stream (use different seeds for training and evaluation).
        size: ``(W, H)``.
        difficulty: float in [0, 1] or a (min, max) range drawn per item.
        texture_dir: folder of texture images, or a list of image files (None: procedural textures).
        texture_split, holdout: "train" / "val" / "all" textures, ``holdout`` fraction kept for
            "val" (see :mod:`affineformer.data.textures`).
        supersample: colour rays per pixel per axis.
        photometric: False / True / :class:`PhotometricConfig` / dict of its fields.
        family: scene family of :mod:`affineformer.data.scene_families`, or a list of families or a
            ``{family: weight}`` mapping to draw one per item (from its own random stream, so the
            scenes of a family do not depend on the mix); held-out families are refused.
    """

    def __init__(
        self,
        length: int = 1000,
        seed: int = 0,
        size: tuple[int, int] = (320, 240),
        difficulty: float | tuple[float, float] = 0.5,
        texture_dir: str | Path | None = None,
        texture_split: str = "train",
        holdout: float = 0.2,
        supersample: int = 2,
        photometric: bool | PhotometricConfig | dict = False,
        family: str | list[str] | dict[str, float] = "room",
    ) -> None:
        from .scene_families import FAMILIES

        self.length, self.seed = int(length), int(seed)
        if isinstance(family, str):
            mix = {family: 1.0}
        elif isinstance(family, dict):
            mix = {str(k): float(v) for k, v in family.items()}
        else:
            mix = dict.fromkeys(family, 1.0)
        for name, weight in mix.items():
            if name not in FAMILIES:
                raise UserError(f"unknown scene family {name!r}; choose one of {', '.join(FAMILIES)}")
            if FAMILIES[name].held_out:
                raise UserError(f"scene family {name!r} is held out: training never renders it")
            if weight <= 0:
                raise UserError(f"scene family {name!r} needs a positive weight, got {weight}")
        self.families = list(mix)
        self.family_p = np.array(list(mix.values())) / sum(mix.values())
        self.size = (int(size[0]), int(size[1]))
        self.difficulty = difficulty if isinstance(difficulty, int | float) else tuple(difficulty)
        self.textures = TextureSource(texture_dir, texture_split, holdout)
        self.supersample = int(supersample)
        self.photometric = resolve_photometric(photometric)

    def __len__(self) -> int:
        return self.length

    def family_of(self, index: int) -> str:
        """The scene family of item ``index``."""
        if len(self.families) == 1:
            return self.families[0]
        return self.families[int(np.random.default_rng([self.seed, int(index), 7]).choice(len(self.families),
                                                                                        p=self.family_p))]

    def __getitem__(self, index: int) -> dict:
        return render_pair(
            self.seed,
            index,
            self.size[0],
            self.size[1],
            self.difficulty,
            self.textures,
            self.supersample,
            self.photometric,
            family=self.family_of(index),
        )
