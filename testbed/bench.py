"""`python -m testbed.bench`: closed-loop ticks per second and milliseconds per stage."""

from __future__ import annotations

import sys
import time

from core.cli import Parser, UsageError, fail
from core.plugins import PluginLoadError
from gate.rule import GATE_RULE
from sim.runner import AGENT_STREAM, run_route
from sim.vehicle import DT
from testbed.runspec import add_run_arguments, spec_from_args

PROG = "python -m testbed.bench"
STAGES = ("physics", "traffic", "render", "lidar", "attack", "agent", "detector", "criteria")


def main(argv=None) -> int:
    p = Parser(prog=PROG, description="Measure closed-loop speed: ticks/s, ms per stage, real-time factor.")
    add_run_arguments(p)
    p.add_argument("--frames", type=int, default=600, help="ticks to run (default 600 = 30 simulated s)")
    p.add_argument("--env", action="store_true", help="also drive the same ticks through the Gymnasium env and compare a step with a tick")
    args = p.parse_args(argv)
    if args.frames < 1:
        return fail(PROG, f"--frames must be >= 1, got {args.frames}")
    spec = spec_from_args(args)
    try:
        route = spec.routes()[0]
        agent = spec.make_agent()
        detector = spec.make_detector()
        config = spec.sim_config()
    except (ValueError, UsageError, PluginLoadError, FileNotFoundError) as e:  # unknown names, missing weights or bank
        return fail(PROG, str(e))
    log = run_route(agent, route, spec.seed, config=config, progress=False, max_frames=args.frames, detector=detector, watch_rule=GATE_RULE)
    r = log.result
    if log.failed is not None or r["status"] == "interrupted":  # timings of a run cut short by a fault would mislead
        err = r.get(f"{log.failed}_error", {})
        what = f"{log.failed} failed at frame {err.get('frame')} ({err.get('type')}: {err.get('message')})" if log.failed else "interrupted"
        print(f"{PROG}: {what} after {r['frames']} of {args.frames} frames; no timings", file=sys.stderr)
        if log.user_traceback:
            print(log.user_traceback, file=sys.stderr, end="")
        return 130 if log.failed is None else 1
    tps = r["ticks_per_second"]
    print(
        f"agent {r['agent']}  route {r['route']}  traffic {r['traffic']}  attack {r['attack']['name']}  "
        f"cameras 3 x {spec.width}x{spec.height}  frames {r['frames']}"
    )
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
    print(
        f"ticks/s {tps:.1f}   real-time factor {tps * DT:.2f}x   agent's share {agent_ms:.2f} of {per_tick:.2f} ms per tick ({100 * agent_ms / per_tick:.0f} %)"
    )
    if args.env:
        tick_ms = per_tick - agent_ms - r["ms_per_stage"].get("detector", 0.0)
        step_ms = env_step_ms(spec, args.frames)
        print(f"env step {step_ms:.2f} ms   route tick without the agent {tick_ms:.2f} ms   ratio {step_ms / tick_ms:.3f}")
    return 0


def env_step_ms(spec, frames: int) -> float:
    """Mean milliseconds of one TownDrive.step (the agent's own time left out) over the spec's first `frames` ticks."""
    import numpy as np

    from testbed.env import TownDrive
    from testbed.runspec import RunSpec

    env = TownDrive(**{key: getattr(spec, key) for key in RunSpec.options("env")} | {"route": spec.route_names()[0]})
    agent = spec.make_agent()
    privileged = bool(getattr(agent, "privileged", False))
    try:
        env.reset(seed=spec.seed)
        agent.reset(env.route, np.random.default_rng([spec.seed, AGENT_STREAM]))
        total, n = 0.0, 0
        for _ in range(frames):
            c = agent.act(env.obs, env.sim.world_view()) if privileged else agent.act(env.obs)
            t0 = time.perf_counter()
            _, _, terminated, truncated, _ = env.step([c.steer, c.throttle, c.brake])
            total += time.perf_counter() - t0
            n += 1
            if terminated or truncated:
                break
    finally:
        env.close()
    return 1000.0 * total / max(n, 1)


if __name__ == "__main__":
    sys.exit(main())
