"""Build a town as a PyBullet scene that is cheap to render on a CPU.

TinyRenderer's cost is mostly pixel fill (measured: the textured ground alone was 9 of 19 ms per
3-camera frame), so the flat ground (roads, sidewalks, markings) is not a body at all: the cameras
project the ground image with an exact plane homography (see testbed.sensors) and TinyRenderer draws
only what stands on it. Every static thing (buildings, trees, poles, signs, light housings) is merged
into a few textured meshes sharing one atlas. Traffic-light lamps and actors are separate bodies,
created once and moved (never removed: removeBody leaks shapes). Lidar ray casts use a second client
with collision shapes only, because TinyRenderer draws collision shapes of bodies without visuals.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from reports.io import atomic_path
from worlds.bullet import pb
from worlds.generate import N_FACADES
from worlds.texture import (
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
)
from worlds.town import Town

TEXTURE_VERSION = "v6"  # bump when town geometry or textures change: caches are keyed on it (v6: the trim fix)
MAX_VERTS = 6000  # vertices per merged mesh body
CHUNK = 40.0  # m, side of the cells static geometry is merged in (the unit of view culling)
LAMP_COLOURS = {"red": (1.0, 0.08, 0.05, 1.0), "yellow": (1.0, 0.8, 0.05, 1.0), "green": (0.1, 1.0, 0.25, 1.0)}
LAMP_SLOT = {"red": 0.82, "yellow": 0.0, "green": -0.82}


def cache_dir() -> Path:
    """Where generated textures are cached (XDG cache, overridable with AD2_CACHE)."""
    base = os.environ.get("AD2_CACHE") or os.path.join(os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "ad2-testbed")
    return Path(base)


def _write_png(path: Path, rgb: np.ndarray) -> None:
    with atomic_path(path, ".png") as tmp:
        cv2.imwrite(tmp, rgb[:, :, ::-1])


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


@lru_cache(maxsize=2)
def read_ground(path: str) -> np.ndarray:
    """A cached ground image, decoded once per process (a quarter of a second each time a world is built, as an
    env's every reset does); read-only, as every scene of the town shares it."""
    ground = np.ascontiguousarray(cv2.imread(path, cv2.IMREAD_COLOR)[:, :, ::-1])
    ground.flags.writeable = False
    return ground


class Scene:
    """A town loaded into its own PyBullet DIRECT client."""

    def __init__(self, town: Town) -> None:
        self.town = town
        self.client = pb.connect(pb.DIRECT)  # what the cameras see
        self.ray_client = pb.connect(pb.DIRECT)  # collision shapes only, for lidar ray casts
        folder = cache_dir() / f"{town.name}-{town.seed}-{TEXTURE_VERSION}"
        self._ground(folder)
        self._static(folder)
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
    def _ground(self, folder: Path) -> None:
        """The ground image (roads, sidewalks, markings); cameras project it, TinyRenderer never draws it."""
        path = folder / "ground.png"
        if path.exists():
            self.ground = read_ground(str(path))
        else:
            self.ground, _ = ground_image(self.town, np.random.default_rng([self.town.seed, 0x6E0]))
            _write_png(path, self.ground)
        self.ground_origin = np.array(self.town.bounds[:2], dtype=float)
        self.ground_res = RES

    def _static(self, folder: Path) -> None:
        """Merge static geometry into one textured mesh per CHUNK x CHUNK metre cell (for culling)."""
        atlas = folder / "atlas.png"
        if not atlas.exists():
            _write_png(atlas, atlas_image(np.random.default_rng([self.town.seed, 0xA71]), N_FACADES))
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
