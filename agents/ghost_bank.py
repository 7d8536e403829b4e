"""`python -m agents.ghost_bank`: steal ghost objects for SNAL from testbed renders in training towns.

An offline driver beside agents.collect: it drives the simulator, so it lives outside `attacks/`,
which stays pure image functions that never see the simulator or an agent.

The expert drives training routes in dense traffic; every few seconds the three cameras render
with TinyRenderer's segmentation mask. Vehicles and pedestrians are their own bodies, so the mask
cuts them out exactly. Lights and stop signs are merged into static meshes, so their crops are the
static-mesh (and lamp) pixels inside the projection of their 3D box whose depth lies in the box's
depth range (so the building behind a sign is not stolen with it).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from agents.expert import Expert
from attacks.snal import BANK, checked_bank
from core.cli import Parser, fail
from core.io import atomic_save_npz
from sim.criteria import Criteria
from sim.simulation import SimConfig, Simulation
from worlds.catalog import is_training_town
from worlds.routes import load_route

PROG = "python -m agents.ghost_bank"
MAX_SIDE = 40  # px: crops are stored at most this large
MIN_PIXELS = 40
PER_CLASS = 40


def project(points: np.ndarray, eye: np.ndarray, yaw: float, focal: float, w: int, h: int) -> np.ndarray | None:
    """Pixel (u, v) of 3D points for a level camera at `eye` looking along `yaw`; None if any is behind."""
    fwd = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    d = points - eye
    z = d @ fwd
    if np.any(z < 0.5):
        return None
    return np.stack([(w / 2 - 0.5) + focal * (d @ right) / z, (h / 2 - 0.5) - focal * d[:, 2] / z], axis=1)


def _crop(rgb: np.ndarray, mask: np.ndarray):
    ys, xs = np.nonzero(mask)
    if len(ys) < MIN_PIXELS:
        return None
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    if y0 == 0 or x0 == 0 or y1 == mask.shape[0] or x1 == mask.shape[1]:
        return None  # cut by the image border
    c, m = rgb[y0:y1, x0:x1].copy(), mask[y0:y1, x0:x1].copy()
    s = MAX_SIDE / max(c.shape[:2])
    if s < 1:
        size = (max(1, int(c.shape[1] * s)), max(1, int(c.shape[0] * s)))
        c = cv2.resize(c, size, interpolation=cv2.INTER_AREA)
        m = cv2.resize(m.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
    return c, m


def steal(sim: Simulation, ghosts: dict[str, list]) -> None:
    """Cut every well-visible actor, light and sign out of the current three views."""
    e = sim.ego
    images, seg, dist = sim.cameras.render(e.x, e.y, e.yaw, segmentation=True)
    cfg = sim.cfg.camera
    eye = np.array([e.x + cfg.forward * np.cos(e.yaw), e.y + cfg.forward * np.sin(e.yaw), cfg.mount_height])
    scene = sim.scene
    actor_kind = {}
    for _k, v in enumerate(sim.traffic.vehicle_actor):
        actor_kind[scene.actor_bodies[v][0]] = "vehicle"
    for w in sim.traffic.walker_actor:
        actor_kind[scene.actor_bodies[w][0]] = "pedestrian"
    static = {b for bodies in scene.chunk_bodies for b in bodies}
    for cam, dyaw in enumerate(cfg.yaws_deg):
        yaw = e.yaw + np.radians(dyaw)
        for body, kind in actor_kind.items():
            if len(ghosts[kind]) < PER_CLASS and np.any(seg[cam] == body):
                got = _crop(images[cam], seg[cam] == body)
                if got:
                    ghosts[kind].append(got)
        boxes = [("light", np.asarray(l.head), (0.5, 0.6, 1.35), scene.lamp_bodies[l.id]) for l in sim.town.lights]
        boxes += [("sign", np.array([s.pos[0], s.pos[1], 2.3]), (0.5, 0.5, 0.5), None) for s in sim.town.stop_signs]
        for kind, c, half, lamp in boxes:
            if len(ghosts[kind]) >= PER_CLASS or np.linalg.norm(c[:2] - [e.x, e.y]) > 25:
                continue
            corners = np.array([c + np.array([sx * half[0], sy * half[1], sz * half[2]]) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
            uv = project(corners, eye, yaw, sim.cameras.focal, cfg.width, cfg.height)
            if uv is None:
                continue
            x0, y0 = np.floor(uv.min(0)).astype(int)
            x1, y1 = np.ceil(uv.max(0)).astype(int)
            if x0 < 1 or y0 < 1 or x1 >= cfg.width - 1 or y1 >= cfg.height - 1:
                continue
            fwd = np.array([np.cos(yaw), np.sin(yaw), 0.0])
            z = (corners - eye) @ fwd
            box = np.zeros(seg[cam].shape, bool)
            box[y0:y1, x0:x1] = True
            box &= (dist[cam] > z.min() - 0.3) & (dist[cam] < z.max() + 0.3)
            mask = box & (np.isin(seg[cam], list(static)) | (seg[cam] == lamp if lamp is not None else False))
            got = _crop(images[cam], mask)
            if got:
                ghosts[kind].append(got)


def main(argv=None) -> int:
    p = Parser(prog=PROG, description="Steal SNAL ghost objects from renders of training towns.")
    p.add_argument("--routes", default="town2/route1,town3/route1,seed5/route0", help="training routes to drive")
    p.add_argument("--every", type=int, default=20, help="ticks between stolen frames")
    p.add_argument("--out", default=str(BANK))
    args = p.parse_args(argv)
    if args.every < 1:
        return fail(PROG, f"--every must be >= 1 tick, got {args.every}")
    names = [r.strip() for r in args.routes.split(",") if r.strip()]
    try:
        for name in names:
            if not is_training_town(name.split("/")[0]):
                raise ValueError(f"route {name!r} is not in a training town; valid towns: town2, town3, seedN with N < 1000")
            load_route(name)
    except ValueError as e:
        return fail(PROG, str(e))
    ghosts: dict[str, list] = {"vehicle": [], "pedestrian": [], "light": [], "sign": []}
    t0 = time.perf_counter()
    for seed, name in enumerate(names):
        route = load_route(name)
        sim = Simulation(route, seed, SimConfig(traffic="dense"))
        expert = Expert()
        expert.reset(route, np.random.default_rng(seed))
        crit = Criteria(route, sim.town)
        obs = sim.reset()
        with tqdm(total=100, desc=f"stealing on {name}", unit="%", leave=False) as bar:
            while not crit.done and min(len(v) for v in ghosts.values()) < PER_CLASS:
                obs = sim.step(expert.act(obs, sim.world_view()))
                crit.update(sim.tick())
                if sim.frame % args.every == 0:
                    steal(sim, ghosts)
                bar.n = int(crit.completion.percentage)
                bar.set_postfix({k: len(v) for k, v in ghosts.items()})
                bar.refresh()
        sim.close()
    flat = [(c, m, k) for k, items in ghosts.items() for c, m in items]
    if not flat:
        return fail(PROG, "no ghosts found")
    arrays = {"count": np.array(len(flat)), "classes": np.array([k for _, _, k in flat])}
    for i, (c, m, _) in enumerate(flat):
        arrays[f"rgb{i}"], arrays[f"mask{i}"] = c, m.astype(np.uint8)
    try:
        checked_bank(arrays)  # what SNAL's loader checks: a bank it would refuse is never written
    except ValueError as e:
        return fail(PROG, f"the stolen ghosts do not make a bank SNAL can load: {e}")
    out = Path(args.out)
    atomic_save_npz(out, **arrays)
    print(
        f"{len(flat)} ghosts ({', '.join(f'{k} {len(v)}' for k, v in ghosts.items())}) -> {out} "
        f"({out.stat().st_size / 1e3:.0f} kB) in {time.perf_counter() - t0:.0f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
