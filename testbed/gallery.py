"""`python -m testbed.gallery`: the three cameras clean and under each attack, same frame (the paper's Figure 3)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from agents.expert import Expert
from attacks.esia import ESIA
from attacks.poltergeist import Poltergeist
from attacks.snal import SNAL
from core.cli import Parser, UsageError, fail, writable_dir
from sim.criteria import route_timeout
from sim.simulation import SimConfig, Simulation
from sim.vehicle import DT
from worlds.routes import load_route

PROG = "python -m testbed.gallery"


def main(argv=None) -> int:
    p = Parser(prog=PROG, description="Write a PNG of the three cameras clean and under Poltergeist, SNAL and ESIA.")
    p.add_argument("--route", default="town1/route0")
    p.add_argument("--frame", type=int, default=300, help="frame of the route to show (the expert drives there)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/gallery.png")
    args = p.parse_args(argv)
    try:
        route = load_route(args.route)
        last = int(route_timeout(route) / DT)
        if not 0 <= args.frame <= last:
            raise UsageError(f"--frame must be in 0..{last} (the route's time budget at 20 Hz), got {args.frame}")
        if args.seed < 0:
            raise UsageError(f"--seed must be a non-negative integer, got {args.seed}")
        out = Path(args.out)
        writable_dir(out.parent)
        attacks = [("Poltergeist θ=20°", Poltergeist()), ("SNAL ε=8", SNAL(epsilon=8)), ("SNAL ε=4", SNAL(epsilon=4)), ("ESIA high", ESIA("high"))]
    except (ValueError, UsageError, FileNotFoundError) as e:
        return fail(PROG, str(e))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from core.io import atomic_savefig

    sim = Simulation(route, args.seed, SimConfig(traffic="dense"))
    expert = Expert()
    expert.reset(route, np.random.default_rng(args.seed))
    obs = sim.reset()
    while obs.frame < args.frame:
        obs = sim.step(expert.act(obs, sim.world_view()))
    sim.close()
    clean = obs.cameras
    rows = [("clean", clean)]
    for label, attack in attacks:
        adv = attack(clean, np.random.default_rng(args.seed))
        rows.append((label, adv))
        if label.startswith("SNAL ε=8"):
            diff = np.abs(adv.astype(int) - clean.astype(int))
            rows.append((f"|SNAL ε=8 − clean| × 16 (max {diff.max()})", np.clip(diff * 16, 0, 255).astype(np.uint8)))
    fig, axes = plt.subplots(len(rows), 1, figsize=(9, 1.95 * len(rows) + 0.3), squeeze=False)
    for ax, (label, cams) in zip(axes[:, 0], rows):
        ax.imshow(np.concatenate(list(cams), axis=1), interpolation="nearest")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_ylabel(label, fontsize=8)
    axes[0, 0].set_title(f"{route.name}, frame {args.frame}: left | centre | right", fontsize=10)
    fig.tight_layout()
    atomic_savefig(fig, out, dpi=110)
    plt.close(fig)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
