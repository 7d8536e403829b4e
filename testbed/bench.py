"""`python -m testbed.bench`: closed-loop ticks per second and milliseconds per stage."""
from __future__ import annotations

import sys
from dataclasses import replace

from agents.registry import AgentLoadError, load_agent
from attacks import ATTACKS, make_attack
from testbed.cli import Parser, fail
from testbed.runner import run_route
from testbed.sensors import CameraConfig
from testbed.sim import TRAFFIC_PRESETS, SimConfig
from testbed.vehicle import DT
from worlds.routes import load_route

PROG = "python -m testbed.bench"
STAGES = ("physics", "traffic", "render", "lidar", "attack", "agent", "detector", "criteria")


def main(argv=None) -> int:
    p = Parser(prog=PROG, description="Measure closed-loop speed: ticks/s, ms per stage, real-time factor.")
    p.add_argument("--agent", default="expert")
    p.add_argument("--route", default="town1/route0")
    p.add_argument("--traffic", default="dense", choices=TRAFFIC_PRESETS)
    p.add_argument("--frames", type=int, default=600, help="ticks to run (default 600 = 30 simulated s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--attack", default="none", choices=ATTACKS, help="attack every frame and time it")
    p.add_argument("--epsilon", type=int, default=8, choices=(4, 8))
    p.add_argument("--severity", default="high", choices=("low", "med", "high"))
    p.add_argument("--width", type=int, default=160)
    p.add_argument("--height", type=int, default=96)
    args = p.parse_args(argv)
    if args.frames < 1:
        return fail(PROG, f"--frames must be >= 1, got {args.frames}")
    try:
        route = load_route(args.route)
        agent = load_agent(args.agent)
        attack = make_attack(args.attack, epsilon=args.epsilon, severity=args.severity)
    except (ValueError, AgentLoadError, FileNotFoundError) as e:  # unknown names, missing weights or bank
        return fail(PROG, str(e))
    config = SimConfig(camera=replace(CameraConfig(), width=args.width, height=args.height), traffic=args.traffic, attack=attack)
    log = run_route(agent, route, args.seed, config, progress=False, max_frames=args.frames)
    r = log.result
    tps = r["ticks_per_second"]
    print(f"agent {r['agent']}  route {r['route']}  traffic {r['traffic']}  attack {r['attack']['name']}  cameras 3 x {args.width}x{args.height}  frames {r['frames']}")
    print(f"{'stage':<10}{'ms/tick':>9}")
    total = 0.0
    for stage in STAGES:
        ms = r["ms_per_stage"].get(stage)
        if ms is not None:
            total += ms
            print(f"{stage:<10}{ms:>9.2f}")
    print(f"{'other':<10}{max(1000.0 / tps - total, 0.0):>9.2f}")
    per_tick = 1000.0 / tps
    agent_ms = r["ms_per_stage"].get("agent", 0.0)
    print(f"ticks/s {tps:.1f}   real-time factor {tps * DT:.2f}x   agent's share {agent_ms:.2f} of {per_tick:.2f} ms per tick ({100 * agent_ms / per_tick:.0f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
