"""Build a town as a PyBullet scene that is cheap to render on a CPU.

TinyRenderer's cost is mostly pixel fill (measured: the textured ground alone was 9 of 19 ms per
3-camera frame), so the flat ground (roads, sidewalks, markings) is not a body at all: the cameras
project the ground image with an exact plane homography (see sim.sensors) and TinyRenderer draws
only what stands on it. Every static thing (buildings, trees, poles, signs, light housings) is merged
into a few textured meshes sharing one atlas. Traffic-light lamps and actors are separate bodies,
created once and moved (never removed: removeBody leaks shapes). Lidar ray casts use a second client
with collision shapes only, because TinyRenderer draws collision shapes of bodies without visuals.

The ground image and the atlas are generated once per town into a cache folder (`cache_dir()`), with a digest file
written beside them; each process checks the cache against it before use and rebuilds a cache that does not match,
saying so in one line on stderr (`texture_cache_digest` gives the digest a run's provenance can record).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from core.io import atomic_path, atomic_write_json, file_sha256
from worlds.bullet import pb
from worlds.catalog import load_town
from worlds.generate import N_FACADES
from worlds.texture import (
    ATLAS_SHAPE,
    CELL_GREY,
    CELL_HOUSING,
    CELL_LEAF,
    CELL_POLE,
    CELL_ROOF,
    CELL_STOP,
    CELL_TRUNK,
    RES,
    atlas_image,
    cell_uv,
    ground_image,
    ground_shape,
)
from worlds.town import Town

try:
    import fcntl
except ImportError:  # Windows: no advisory locks; parallel first builds then just build twice
    fcntl = None

TEXTURE_VERSION = "v6"  # bump when town geometry or textures change: caches are keyed on it (v6: the trim fix)
GROUND, ATLAS = "ground.png", "atlas.png"  # the cached images
DIGEST_FILE = "digest.json"  # beside them: each image's file and pixel digests, written last when the cache is built
NOT_BUILT = "not built"
MAX_VERTS = 6000  # vertices per merged mesh body
CHUNK = 40.0  # m, side of the cells static geometry is merged in (the unit of view culling)
LAMP_COLOURS = {"red": (1.0, 0.08, 0.05, 1.0), "yellow": (1.0, 0.8, 0.05, 1.0), "green": (0.1, 1.0, 0.25, 1.0)}
LAMP_SLOT = {"red": 0.82, "yellow": 0.0, "green": -0.82}


def cache_dir() -> Path:
    """Where generated textures are cached (XDG cache, overridable with AD2_CACHE)."""
    base = os.environ.get("AD2_CACHE") or os.path.join(os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "ad2-testbed")
    return Path(base)


@dataclass(frozen=True)
class TextureCache:
    """A town's cached textures, checked: the ground image (read-only: every scene of the town shares it), the
    atlas file PyBullet loads by path, and the digest of both images' pixels."""

    folder: Path
    ground: np.ndarray
    atlas: Path
    digest: str


def cache_folder(town: Town) -> Path:
    """The folder of a town's texture cache (keyed on the texture version)."""
    return cache_dir() / f"{town.name}-{town.seed}-{TEXTURE_VERSION}"


def pixel_digest(rgb: np.ndarray) -> str:
    """sha256 of an image's shape and pixels, hex: the same for the same pixels, whatever PNG encoder stored them."""
    return hashlib.sha256(f"{rgb.shape}".encode() + np.ascontiguousarray(rgb).tobytes()).hexdigest()


def cache_digest(images: dict[str, str]) -> str:
    """The digest of a whole cache from its images' pixel digests (sha256 of `name digest` lines, in name order)."""
    return hashlib.sha256("".join(f"{name} {images[name]}\n" for name in sorted(images)).encode()).hexdigest()


def fresh_textures(town: Town) -> dict[str, np.ndarray]:
    """The town's textures as generated from its seed (RGB): what a cache must hold."""
    ground, _ = ground_image(town, np.random.default_rng([town.seed, 0x6E0]))
    return {GROUND: ground, ATLAS: atlas_image(np.random.default_rng([town.seed, 0xA71]), N_FACADES)}


def read_png(path: Path) -> np.ndarray | None:
    """An RGB image file, read-only; None if it cannot be decoded."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        return None
    rgb = np.ascontiguousarray(bgr[:, :, ::-1])
    rgb.flags.writeable = False
    return rgb


def write_png(path: Path, rgb: np.ndarray) -> None:
    """An RGB image as a PNG file, written atomically."""
    with atomic_path(path, ".png") as tmp:
        if not cv2.imwrite(tmp, rgb[:, :, ::-1]):
            raise OSError(f"cannot write {path}")


def read_cache(folder: Path, town: Town) -> TextureCache | str:
    """The town's cache in `folder` if each image is the file its digest file recorded when the cache was built
    (checked before decoding: a damaged PNG is never handed to the decoder) and decodes to the shape the town's
    textures have; else the reason it is not (NOT_BUILT when there is nothing)."""
    if not any((folder / name).exists() for name in (GROUND, ATLAS, DIGEST_FILE)):
        return NOT_BUILT
    if not (folder / DIGEST_FILE).exists():
        return f"it has no {DIGEST_FILE} (it was made before caches were checked)"
    try:
        recorded = json.loads((folder / DIGEST_FILE).read_text())
    except (OSError, ValueError) as e:
        return f"its {DIGEST_FILE} cannot be read ({type(e).__name__})"
    images, digests = {}, {}
    for name, shape in ((GROUND, ground_shape(town)), (ATLAS, ATLAS_SHAPE)):
        entry = recorded.get(name) if isinstance(recorded, dict) else None
        if not (isinstance(entry, dict) and isinstance(entry.get("file"), str) and isinstance(entry.get("pixels"), str)):
            return f"its {DIGEST_FILE} records no digests of {name}"
        if not (folder / name).is_file():
            return f"{name} is missing"
        if file_sha256(folder / name) != entry["file"]:
            return f"{name} is not the file {DIGEST_FILE} recorded (sha256 differs)"
        rgb = read_png(folder / name)
        if rgb is None or rgb.shape != shape:
            return f"{name} does not decode to the town's {shape[1]} x {shape[0]} px"
        images[name], digests[name] = rgb, entry["pixels"]
    return TextureCache(folder, images[GROUND], folder / ATLAS, cache_digest(digests))


def build_cache(folder: Path, town: Town) -> TextureCache:
    """Generate the town's textures into `folder`: the images first, then the digest file that vouches for them
    (each image's file and pixel digests)."""
    images = fresh_textures(town)
    recorded = {}
    for name, rgb in images.items():
        write_png(folder / name, rgb)
        rgb.flags.writeable = False
        recorded[name] = {"file": file_sha256(folder / name), "pixels": pixel_digest(rgb)}
    atomic_write_json(folder / DIGEST_FILE, recorded)
    return TextureCache(folder, images[GROUND], folder / ATLAS, cache_digest({name: d["pixels"] for name, d in recorded.items()}))


@contextmanager
def build_lock(folder: Path) -> Iterator[None]:
    """Hold the cache folder's lock file: processes that start together (a sweep's workers) build a missing cache
    once, and none reads a half-built one as bad (no lock where the platform has no fcntl)."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "a") as f:
        if fcntl is not None:
            fcntl.flock(f, fcntl.LOCK_EX)
        yield  # closing the file releases the lock


def file_stamp(folder: Path) -> tuple:
    """What changes when a cache file is replaced or edited: each file's inode, size and modification time."""
    stamp = []
    for name in (GROUND, ATLAS, DIGEST_FILE):
        try:
            st = (folder / name).stat()
            stamp.append((st.st_ino, st.st_size, st.st_mtime_ns))
        except OSError:
            stamp.append(None)
    return tuple(stamp)


_CHECKED: dict[Path, tuple[tuple, TextureCache]] = {}  # per process: a checked cache is not decoded again until it changes
KEEP_CHECKED = 2  # towns whose ground images a process keeps decoded (each is tens of MB)


def texture_cache(town: Town) -> TextureCache:
    """The town's texture cache, checked (shapes and pixel digests) and built, or rebuilt, where it is missing or
    bad: a rebuild logs one line on stderr and gives the same files as a fresh build."""
    folder = cache_folder(town)
    known = _CHECKED.get(folder)
    if known is not None and known[0] == file_stamp(folder):
        return known[1]
    cache = read_cache(folder, town)
    if not isinstance(cache, TextureCache):
        with build_lock(folder):
            cache = read_cache(folder, town)  # another process may have built it while this one waited
            if not isinstance(cache, TextureCache):
                if cache != NOT_BUILT:
                    print(f"rebuilt the texture cache at {folder}: {cache}", file=sys.stderr)
                cache = build_cache(folder, town)
    _CHECKED.pop(folder, None)
    while len(_CHECKED) >= KEEP_CHECKED:
        _CHECKED.pop(next(iter(_CHECKED)))
    _CHECKED[folder] = (file_stamp(folder), cache)
    return cache


def texture_cache_digest(town: str | Town) -> str:
    """The digest of a town's textures (its ground and atlas pixels), from its checked cache: what a run's
    provenance records so that two runs can be shown to have seen the same world."""
    return texture_cache(load_town(town) if isinstance(town, str) else town).digest


class MeshBuilder:
    """Accumulates textured quads and boxes into vertex/uv/normal/index lists."""

    def __init__(self) -> None:
        self.v, self.n, self.uv, self.i = [], [], [], []

    def quad(self, corners, normal, uv_rect) -> None:
        u0, v0, u1, v1 = uv_rect
        base = len(self.v)
        self.v.extend(list(map(float, c)) for c in corners)
        self.n.extend([list(map(float, normal))] * 4)
        self.uv.extend([[u0, v1], [u1, v1], [u1, v0], [u0, v0]])
        self.i.extend([base, base + 1, base + 2, base, base + 2, base + 3])

    def box(self, centre, yaw, size, side_cell, top_cell=None, front_cell=None) -> None:
        """Box without a bottom face; `front_cell` textures the +x face (local frame)."""
        cx, cy, cz = centre
        l, w, h = size
        c, s = np.cos(yaw), np.sin(yaw)
        ax, ay = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
        o = np.array([cx, cy, cz])
        hx, hy, hz = ax * l / 2, ay * w / 2, np.array([0, 0, h / 2])
        faces = [
            (ax, [o + hx - hy - hz, o + hx + hy - hz, o + hx + hy + hz, o + hx - hy + hz], front_cell or side_cell),
            (-ax, [o - hx + hy - hz, o - hx - hy - hz, o - hx - hy + hz, o - hx + hy + hz], side_cell),
            (ay, [o + hx + hy - hz, o - hx + hy - hz, o - hx + hy + hz, o + hx + hy + hz], side_cell),
            (-ay, [o - hx - hy - hz, o + hx - hy - hz, o + hx - hy + hz, o - hx - hy + hz], side_cell),
            (np.array([0, 0, 1.0]), [o - hx - hy + hz, o + hx - hy + hz, o + hx + hy + hz, o - hx + hy + hz], top_cell or side_cell),
        ]
        for normal, corners, cell in faces:
            self.quad(corners, normal, cell_uv(cell))

    def bodies(self, client: int, texture: int) -> list[int]:
        """Create visual-only bodies, split so that no mesh exceeds MAX_VERTS."""
        ids = []
        for start in range(0, len(self.v), MAX_VERTS):
            stop = min(start + MAX_VERTS, len(self.v))
            tris = np.asarray(self.i).reshape(-1, 3)
            idx = (tris[(tris[:, 0] >= start) & (tris[:, 0] < stop)] - start).ravel().tolist()
            vs = pb.createVisualShape(
                pb.GEOM_MESH, vertices=self.v[start:stop], indices=idx, uvs=self.uv[start:stop], normals=self.n[start:stop], physicsClientId=client
            )
            body = pb.createMultiBody(baseVisualShapeIndex=vs, physicsClientId=client)
            pb.changeVisualShape(body, -1, textureUniqueId=texture, rgbaColor=[1, 1, 1, 1], physicsClientId=client)
            ids.append(body)
        return ids


class Scene:
    """A town loaded into its own PyBullet DIRECT client."""

    def __init__(self, town: Town) -> None:
        self.town = town
        textures = texture_cache(town)  # first: a cache that cannot be written leaves no PyBullet client open
        self.client = pb.connect(pb.DIRECT)  # what the cameras see
        self.ray_client = pb.connect(pb.DIRECT)  # collision shapes only, for lidar ray casts
        self.ground = textures.ground  # the ground image (roads, sidewalks, markings); cameras project it, TinyRenderer never draws it
        self.ground_origin = np.array(town.bounds[:2], dtype=float)
        self.ground_res = RES
        self._static(textures.atlas)
        self._colliders()
        self._lamps()
        self.actor_bodies: list[tuple[int, int]] = []  # (render body, ray body)
        self.actor_xy = np.zeros((0, 2))
        self.actor_radius = np.zeros(0)
        self.actor_active = np.zeros(0, bool)
        self.actor_shown = np.zeros(0, bool)
        self._actor_z: list[float] = []
        self._actor_pose: list[tuple | None] = []

    # ---- static world -------------------------------------------------------------------
    def _static(self, atlas: Path) -> None:
        """Merge static geometry into one textured mesh per CHUNK x CHUNK metre cell (for culling)."""
        tex = pb.loadTexture(str(atlas), physicsClientId=self.client)
        self.atlas_texture = tex
        cells: dict[tuple[int, int], MeshBuilder] = {}
        extent: dict[tuple[int, int], list[np.ndarray]] = {}

        def builder(x: float, y: float, reach: float) -> MeshBuilder:
            key = (int(np.floor(x / CHUNK)), int(np.floor(y / CHUNK)))
            extent.setdefault(key, []).append(np.array([x, y, reach]))
            return cells.setdefault(key, MeshBuilder())

        for b in self.town.buildings:
            builder(b.x, b.y, 0.5 * np.hypot(b.length, b.width)).box((b.x, b.y, b.height / 2), b.yaw, (b.length, b.width, b.height), b.colour, CELL_ROOF)
        for p in self.town.props:
            mb = builder(p.x, p.y, 1.6)
            if p.kind == "tree":
                mb.box((p.x, p.y, p.height * 0.25), 0.0, (0.35, 0.35, p.height * 0.5), CELL_TRUNK)
                mb.box((p.x, p.y, p.height * 0.68), 0.3, (2.8, 2.8, p.height * 0.55), CELL_LEAF)
                mb.box((p.x, p.y, p.height * 0.72), 1.085, (2.2, 2.2, p.height * 0.5), CELL_LEAF)
            elif p.kind == "lamp":
                mb.box((p.x, p.y, p.height / 2), 0.0, (0.18, 0.18, p.height), CELL_POLE)
                mb.box((p.x, p.y, p.height), 0.0, (0.6, 0.35, 0.2), CELL_GREY)
            elif p.kind == "mast":
                mb.box((p.x, p.y, p.height / 2), 0.0, (0.28, 0.28, p.height), CELL_POLE)
        for light in self.town.lights:
            hx, hy, hz = light.head
            mb = builder(hx, hy, 6.0)
            mb.box((hx, hy, hz), light.yaw, (0.45, 1.0, 2.6), CELL_HOUSING, CELL_HOUSING, CELL_HOUSING)
            arm = np.array([hx, hy]) - light.pole
            mid = light.pole + arm / 2
            mb.box((mid[0], mid[1], hz + 1.15), float(np.arctan2(arm[1], arm[0])), (float(np.linalg.norm(arm)) + 0.3, 0.18, 0.18), CELL_POLE)
        for sign in self.town.stop_signs:
            mb = builder(sign.pos[0], sign.pos[1], 1.0)
            mb.box((sign.pos[0], sign.pos[1], 1.1), 0.0, (0.08, 0.08, 2.2), CELL_POLE)
            mb.box((sign.pos[0], sign.pos[1], 2.3), sign.yaw, (0.05, 0.85, 0.85), CELL_GREY, CELL_GREY, CELL_STOP)
        self.chunk_bodies: list[list[int]] = []
        centres, radii = [], []
        for key in sorted(cells):
            e = np.array(extent[key])
            lo, hi = (e[:, :2] - e[:, 2:]).min(0), (e[:, :2] + e[:, 2:]).max(0)
            centres.append((lo + hi) / 2)
            radii.append(float(np.linalg.norm(hi - lo) / 2))
            self.chunk_bodies.append(cells[key].bodies(self.client, tex))
        self.chunk_centres, self.chunk_radii = np.array(centres), np.array(radii)
        self.chunk_shown = np.ones(len(centres), bool)

    def cull(self, eye: np.ndarray, yaw: float, half_fov: float, far: float) -> None:
        """Hide (alpha 0, which TinyRenderer skips) the static chunks outside a camera's view wedge."""
        d = self.chunk_centres - eye[:2]
        dist = np.linalg.norm(d, axis=1)
        ang = np.abs((np.arctan2(d[:, 1], d[:, 0]) - yaw + np.pi) % (2 * np.pi) - np.pi)
        slack = np.arcsin(np.clip(self.chunk_radii / np.maximum(dist, 1e-6), 0.0, 1.0))
        show = (dist - self.chunk_radii < far) & ((dist <= self.chunk_radii) | (ang <= half_fov + slack))
        for k in np.flatnonzero(show != self.chunk_shown):
            rgba = [1, 1, 1, 1] if show[k] else [1, 1, 1, 0]
            for body in self.chunk_bodies[k]:
                pb.changeVisualShape(body, -1, rgbaColor=rgba, physicsClientId=self.client)
        self.chunk_shown = show
        if len(self.actor_bodies):
            d = self.actor_xy - eye[:2]
            dist = np.linalg.norm(d, axis=1)
            ang = np.abs((np.arctan2(d[:, 1], d[:, 0]) - yaw + np.pi) % (2 * np.pi) - np.pi)
            slack = np.arcsin(np.clip(self.actor_radius / np.maximum(dist, 1e-6), 0.0, 1.0))
            show = self.actor_active & (dist - self.actor_radius < far) & ((dist <= self.actor_radius) | (ang <= half_fov + slack))
            for k in np.flatnonzero(show != self.actor_shown):
                pb.changeVisualShape(self.actor_bodies[k][0], -1, rgbaColor=[1, 1, 1, 1 if show[k] else 0], physicsClientId=self.client)
            self.actor_shown = show

    # ---- actors: vehicles and pedestrians, pooled ------------------------------------------
    def add_actor(self, mesh: MeshBuilder, collision: tuple, radius: float) -> int:
        """Create one pooled actor (visual mesh in local coordinates, collision shape for the lidar)."""
        body = mesh.bodies(self.client, self.atlas_texture)[0]
        pb.changeVisualShape(body, -1, rgbaColor=[1, 1, 1, 0], physicsClientId=self.client)
        if collision[0] == "box":
            shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=list(collision[1]), physicsClientId=self.ray_client)
            z = collision[1][2]
        else:
            shape = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=collision[1], height=collision[2], physicsClientId=self.ray_client)
            z = collision[2] / 2
        ray = pb.createMultiBody(baseCollisionShapeIndex=shape, basePosition=[0, 0, -100], physicsClientId=self.ray_client)
        self.actor_bodies.append((body, ray))
        self._actor_z.append(z)
        self._actor_pose.append(None)
        self.actor_xy = np.vstack([self.actor_xy, [[0.0, 0.0]]])
        self.actor_radius = np.append(self.actor_radius, radius)
        self.actor_active = np.append(self.actor_active, False)
        self.actor_shown = np.append(self.actor_shown, False)
        pb.resetBasePositionAndOrientation(body, [0, 0, -100], [0, 0, 0, 1], physicsClientId=self.client)
        return len(self.actor_bodies) - 1

    def place_actor(self, k: int, x: float, y: float, yaw: float) -> None:
        """Move actor k (both clients); it becomes visible to the cameras and the lidar."""
        if self.actor_active[k] and self._actor_pose[k] == (x, y, yaw):
            return
        self._actor_pose[k] = (x, y, yaw)
        body, ray = self.actor_bodies[k]
        q = [0.0, 0.0, float(np.sin(yaw / 2)), float(np.cos(yaw / 2))]
        pb.resetBasePositionAndOrientation(body, [x, y, 0.0], q, physicsClientId=self.client)
        pb.resetBasePositionAndOrientation(ray, [x, y, self._actor_z[k]], q, physicsClientId=self.ray_client)
        self.actor_xy[k] = (x, y)
        self.actor_active[k] = True

    def hide_actor(self, k: int) -> None:
        """Park actor k below the ground, out of every sensor."""
        body, ray = self.actor_bodies[k]
        pb.resetBasePositionAndOrientation(body, [0, 0, -100], [0, 0, 0, 1], physicsClientId=self.client)
        pb.resetBasePositionAndOrientation(ray, [0, 0, -100], [0, 0, 0, 1], physicsClientId=self.ray_client)
        self.actor_active[k] = False

    def _colliders(self) -> None:
        """Collision-only bodies for lidar ray casts, in their own client (TinyRenderer would draw them).

        No ground plane: its infinite bounding box would meet every ray; the lidar handles z = 0.
        """
        c = self.ray_client
        for b in self.town.buildings:
            shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[b.length / 2, b.width / 2, b.height / 2], physicsClientId=c)
            pb.createMultiBody(
                baseCollisionShapeIndex=shape,
                basePosition=[b.x, b.y, b.height / 2],
                baseOrientation=pb.getQuaternionFromEuler([0, 0, b.yaw]),
                physicsClientId=c,
            )
        for p in self.town.props:
            r = p.radius if p.kind != "tree" else 0.3
            shape = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=r, height=p.height, physicsClientId=c)
            pb.createMultiBody(baseCollisionShapeIndex=shape, basePosition=[p.x, p.y, p.height / 2], physicsClientId=c)

    def _lamps(self) -> None:
        """One lit lamp body per signal head, moved to the slot of the current colour."""
        vs = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[0.04, 0.38, 0.38], rgbaColor=LAMP_COLOURS["red"], physicsClientId=self.client)
        self.lamp_bodies = []
        self.lamp_state: list[str | None] = []
        for _light in self.town.lights:
            body = pb.createMultiBody(baseVisualShapeIndex=vs, basePosition=[0, 0, -50], physicsClientId=self.client)
            self.lamp_bodies.append(body)
            self.lamp_state.append(None)

    # ---- dynamic state ------------------------------------------------------------------
    def set_light(self, index: int, state: str) -> None:
        """Show light `index` as red, yellow or green (only touches PyBullet on a change)."""
        if self.lamp_state[index] == state:
            return
        light = self.town.lights[index]
        face = np.array([np.cos(light.yaw), np.sin(light.yaw)]) * 0.24
        pos = [light.head[0] + face[0], light.head[1] + face[1], light.head[2] + LAMP_SLOT[state]]
        body = self.lamp_bodies[index]
        pb.resetBasePositionAndOrientation(body, pos, pb.getQuaternionFromEuler([0, 0, light.yaw]), physicsClientId=self.client)
        pb.changeVisualShape(body, -1, rgbaColor=LAMP_COLOURS[state], physicsClientId=self.client)
        self.lamp_state[index] = state

    def close(self) -> None:
        """Disconnect both PyBullet clients."""
        for c in (self.client, self.ray_client):
            if c is not None and pb.isConnected(c):
                pb.disconnect(c)
        self.client = self.ray_client = None
