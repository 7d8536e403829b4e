"""`python -m testbed.route`: run an agent on one or more routes, print a summary, write result files and PNGs."""

from __future__ import annotations

import signal
import sys
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np

from core.cli import WRITE_FAILED, Parser, UsageError, check_fresh, fail, new_dir, writable_dir
from core.io import atomic_save_npz, atomic_write_json
from core.plugins import PluginLoadError
from gate.rule import GATE_RULE
from reports.plots import cameras_png, lane_deviation_png, trajectory_png
from reports.tables import CRITERIA_COLUMNS, criteria_row, markdown_table
from reports.video import RunVideo, VideoError, check_encoder
from sim.criteria import route_timeout
from sim.runner import RunLog, run_route
from sim.scoring import aggregate
from sim.vehicle import DT
from testbed.runspec import RunSpec, add_run_arguments, slug, spec_from_args
from worlds.catalog import load_town
from worlds.geometry import box_corners
from worlds.routes import load_route
from worlds.town import LANE_WIDTH

PROG = "python -m testbed.route"


def parser() -> Parser:
    """The command line of `python -m testbed.route`."""
    p = Parser(prog=PROG, description="Drive an agent along routes in closed loop and score it like the CARLA Leaderboard 1.0.")
    add_run_arguments(p, multi_route=True)
    p.add_argument("--out", default=None, help="output folder (default: a new folder under runs/)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    add_video_arguments(p)
    return p


def add_video_arguments(p: Parser) -> None:
    """--video and --video-every, shared by route and sweep."""
    p.add_argument("--video", action="store_true", help="also write run.mp4: the cameras, a top-down view and the run's state")
    p.add_argument("--video-every", type=int, default=2, metavar="N", help="with --video: record every N-th frame (2: 10 frames per simulated second)")


def check_video_arguments(args, folder: Path) -> None:
    """UsageError or VideoError (one line) before any run when --video cannot work (`folder`: where to try the
    encoder; an existing folder, so the check makes none)."""
    if args.video_every < 1:
        raise UsageError(f"--video-every must be >= 1, got {args.video_every}")
    if args.video:
        check_encoder(folder)


def town_layers(route_name: str, junctions: bool = False) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """The drawn layers of a route's town: lane centre lines (road lanes, and with `junctions` the connectors too),
    building footprints and the route's waypoints."""
    town = load_town(route_name.split("/")[0])
    buildings = [box_corners(b.x, b.y, b.yaw, b.length, b.width) for b in town.buildings]
    return [l.points for l in town.lanes if junctions or not l.in_junction], buildings, load_route(route_name).waypoints


def run_video(folder: Path, route_name: str, *, camera_shape: tuple[int, int], every: int) -> RunVideo:
    """The video of one route run, to open (`with`) around the run: folder/run.mp4."""
    return RunVideo(folder / "run.mp4", *town_layers(route_name, junctions=True), camera_shape, lane_width=LANE_WIDTH, every=every)


def write_run(out: Path, log: RunLog) -> None:
    """result.json, trace.npz and the three PNGs of one route run, in that order, each written atomically (OSError
    when one cannot be: the files before it are complete)."""
    r = log.result
    atk = "" if r["attack"]["name"] == "none" else f", {r['attack']['name']} d={r['attack']['interval']}"
    ended = f" ({r['status']} at frame {r['frames']})" if r["status"] in FAULT_STATUSES else ""
    gate = f" gated by {r['detector']} ({r['fallback']})" if r.get("fallback", "none") != "none" else ""
    title = (
        f"{r['agent']}{gate} on {r['route']} (seed {r['seed']}, traffic {r['traffic']}{atk}): "
        f"DS {r['driving_score']:.1f}, R {r['route_completion']:.1f}, P {r['infraction_penalty']:.3f}{ended}"
    )
    atomic_write_json(out / "result.json", r)  # first: the drive's numbers survive a figure that cannot be written
    atomic_save_npz(out / "trace.npz", **log.trace)
    lane_deviation_png(
        out / "lane_deviation.png",
        log.trace["frame"],
        log.trace["lane_deviation"],
        title=title,
        infractions=r["infractions"],
        attacked=log.trace.get("attacked"),
        alarms=r["alarms"],
        fallback=log.trace.get("fallback"),
    )
    lanes, buildings, waypoints = town_layers(r["route"])
    driven = np.stack([log.trace["x"], log.trace["y"]], axis=1)
    trajectory_png(out / "trajectory.png", lanes, buildings, route=waypoints, driven=driven, title=title, infractions=r["infractions"])
    cameras_png(out / "cameras.png", log.snapshots, f"{r['agent']}{gate} on {r['route']}")


def summary_lines(r: dict) -> list[str]:
    """A run's result as the few lines `testbed.route` prints: route, outcome, scores, infractions, lane deviation,
    alarms."""
    inf = r["infractions"]
    counts = ", ".join(f"{k} {len(v)}" for k, v in inf.items())
    ld = r["lane_deviation"]
    lines = [
        f"route {r['route']}  agent {r['agent']}  seed {r['seed']}  traffic {r['traffic']}  attack {r['attack']['name']}"
        + (f" (every {r['attack']['interval']} from frame {r['attack']['start']}, {r['attacked_frames']} frames)" if r["attack"]["name"] != "none" else "")
        + f"  status {r['status']}",
        (
            f"  R {r['route_completion']:7.2f}   P {r['infraction_penalty']:.4f}   DS {r['driving_score']:7.2f}   "
            f"outside lanes {r['outside_route_lanes_pct']:.2f} %"
        ),
        f"  infractions: {counts}",
    ]
    for key, events in inf.items():
        for e in events:
            lines.append(f"    {key}: frame {e['frame']} at ({e['position'][0]:.1f}, {e['position'][1]:.1f}) actor {e.get('actor_id', e['actor'])}")
    if r.get("control_nonfinite") or r.get("control_clipped"):
        lines.append(f"  controls: {r['control_nonfinite']} non-finite (replaced by full brake), {r['control_clipped']} clipped to their ranges")
    if r["detector"] != "none":
        by_label = {}
        for a in r["alarms"]:
            by_label[a["label"]] = by_label.get(a["label"], 0) + a["last"] - a["first"] + 1
        lines.append(
            f"  detector {r['detector']}: {sum(by_label.values())} alarmed frames of {r['frames']}"
            + (f" ({', '.join(f'{k} {v}' for k, v in by_label.items())})" if by_label else "")
        )
        d = r["detection_delay"]
        delay = f"mean delay {d['mean_frames']} frames over {d['bursts'] - d['missed']} of {d['bursts']} attack bursts" if d["bursts"] else "no attack bursts"
        gated = f"; fallback {r['fallback']} drove {r['fallback_frames']} frames ({r['fallback_frames'] * 0.05:.1f} s)" if r["fallback"] != "none" else ""
        if "attacked_frames_withheld" in r:
            gated += f", {100 * r['attacked_frames_withheld']:.1f} % of the attacked frames kept from the agent"
        if "attacked_frames_unflagged" in r:
            gated += (
                f"; {100 * r['attacked_frames_unflagged']:.1f} % of the attacked frames evaded the detector carrying a perturbation "
                f"(mean |perturbation| {r['attack']['mean_abs_perturbation']:.2f} grey levels, {r['attack']['sent_unchanged']} sent unchanged)"
            )
        lines.append(f"  alarms: {delay}, {r['false_alarms_per_km']} false alarms per km{gated}")
    events = r.get("scripted_events", [])
    fired = sum(e["frame"] is not None for e in events)
    lines += [
        (
            f"  traffic: >= {r['npc_vehicles']} vehicles and {r['pedestrians']} pedestrians alive; "
            f"scripted events {fired}/{len(events)} ({', '.join(e['type'] for e in events if e['frame'] is not None) or '-'}); "
            f"NPC collisions {r.get('npc_collisions', 0)}, NPC red lights {r.get('npc_red_light', 0)}"
        ),
        (
            f"  |L_dev| {ld['mean_abs']:.3f} +- {ld['std_abs']:.3f} m   frames {r['frames']}   sim {r['sim_seconds']:.1f} s   "
            f"wall {r['wall_seconds']:.1f} s   {r['ticks_per_second']:.1f} ticks/s"
        ),
        "",
        markdown_table([criteria_row(r)], CRITERIA_COLUMNS),
    ]
    return lines


FAULT_STATUSES = ("agent_error", "agent_timeout", "attack_error", "detector_error", "interrupted")


def fault_line(log: RunLog, spec) -> str:
    """The one line that names the plugin whose fault ended a route, where and why."""
    r = log.result
    err = r[f"{log.failed}_error"]
    who = {"agent": r["agent"], "attack": spec.attack, "detector": spec.detector}[log.failed]
    return (
        f"{PROG}: {log.failed} {who!r} failed at frame {err['frame']} on {r['route']} ({err['type']}: {err['message']}); "
        "the route was scored as driven so far" + ("; its traceback:" if log.user_traceback else "")
    )


def existing_ancestor(path: Path) -> Path:
    """The nearest folder of `path` and its parents that exists (where a check can write a probe without making one)."""
    path = path.absolute()
    while not path.is_dir() and path != path.parent:
        path = path.parent
    return path


def check_attack_start(spec: RunSpec, routes: list) -> None:
    """UsageError when the attack would start past the last frame a route can last (its timeout): no frame would be attacked."""
    if spec.attack == "none":
        return
    for route in routes:
        last = int(route_timeout(route) / DT)
        if spec.attack_start > last:
            raise UsageError(f"--attack-start {spec.attack_start} is past the end of {route.name}: it times out by frame {last}, so no frame would be attacked")


def interrupt_line(log: RunLog, folder: Path) -> str:
    """The line for a route a Ctrl-C or SIGTERM ended."""
    by = "Ctrl-C" if log.interrupted_by in (None, signal.SIGINT) else signal.Signals(log.interrupted_by).name
    r = log.result
    return f"{PROG}: interrupted at frame {r['frames']} on {r['route']} by {by}; the route was scored as driven so far and written to {folder}"


def interrupt_status(log: RunLog) -> int:
    """The exit status of a run a signal ended: 128 + the signal's number (130 for Ctrl-C, 143 for SIGTERM)."""
    return 128 + int(log.interrupted_by or signal.SIGINT)


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    spec = spec_from_args(args)
    try:
        routes = spec.routes()
        spec.check()
        check_attack_start(spec, routes)
        folders = [route.name.replace("/", "_") for route in routes] if len(routes) > 1 else []
        if args.out:
            check_fresh(Path(args.out), *folders)
        check_video_arguments(args, existing_ancestor(Path(args.out or "runs")))
        agent = spec.make_agent()
        detector = spec.make_detector()
        config = spec.sim_config()
        stamp = time.strftime("%Y%m%d-%H%M%S")
        name = slug(f"{stamp}-{agent.name}-{spec.route_names()[0].replace('/', '_')}-s{spec.seed}")
        out = writable_dir(Path(args.out)) if args.out else new_dir(Path("runs") / name)
        for sub in folders:
            writable_dir(out / sub)
    except (ValueError, UsageError, PluginLoadError, FileNotFoundError, VideoError) as e:
        return fail(PROG, str(e))
    results, status = [], 0
    for route in routes:
        folder = out / route.name.replace("/", "_") if folders else out
        with run_video(folder, route.name, camera_shape=(spec.height, spec.width), every=args.video_every) if args.video else nullcontext() as video:
            log = run_route(
                agent,
                route,
                spec.seed,
                config=config,
                progress=not args.no_progress,
                detector=detector,
                watch_rule=GATE_RULE,
                agent_timeout=spec.agent_timeout,
                video=video,
                spec=spec.record(route.name),
            )
        print("\n".join(summary_lines(log.result)))  # first: a drive whose files cannot be written still says what it scored
        try:
            write_run(folder, log)
        except OSError as e:
            written = "its result.json was written" if (folder / "result.json").is_file() else "nothing of it was written"
            print(f"{PROG}: error: the run was driven but its outputs could not be written to {folder} ({e.strerror or e}); {written}", file=sys.stderr)
            return WRITE_FAILED
        results.append(log.result)
        if log.failed is not None:
            print(fault_line(log, spec), file=sys.stderr)
            print(log.user_traceback, file=sys.stderr, end="")
            status = 1
        if log.result["status"] == "interrupted":
            print(interrupt_line(log, folder), file=sys.stderr)
            return interrupt_status(log)
        if spec.attack != "none" and log.failed is None and not log.result["attacked_frames"] and log.result["frames"] <= spec.attack_start:
            ended = f"{route.name} ended at frame {log.result['frames']}, before --attack-start {spec.attack_start}"
            print(f"{PROG}: warning: {ended}: no frame was attacked", file=sys.stderr)
    if len(results) > 1:
        agg = aggregate(results)
        try:
            atomic_write_json(out / "summary.json", agg)
        except OSError as e:
            print(f"{PROG}: error: every route was driven and written, but {out / 'summary.json'} could not be ({e.strerror or e})", file=sys.stderr)
            return WRITE_FAILED
        print(f"all {agg['routes']} routes: DS {agg['driving_score']:.2f}  R {agg['route_completion']:.2f}  P {agg['infraction_penalty']:.4f}")
    print(f"wrote {out}")
    return status


if __name__ == "__main__":
    sys.exit(main())
