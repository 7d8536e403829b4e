"""`python -m testbed.sweep --preset paper`: the paper's attack grid for both learned agents, resumable.

Each run writes its own folder (result.json once scored, written whole; a sweep removes it again if the
run's figures cannot be written, so its presence means the run finished); a rerun
skips finished runs and redoes missing and failed ones. A run fails when its agent raises or times out
(result.json says agent_error / agent_timeout, scored as driven, and the tables mark its cell) or when
its worker crashes (no result.json); either way error.txt in its folder holds the message, and the other
runs go on. Runs go in parallel over local cores. At the end the
paper's Tables 2-4 and the appendix's infraction tables are written as Markdown and CSV, plus Figure 4, and (for
fuser and safety) paper_vs_ours.md / .csv, the paper's Tables 2-4 beside ours, and claims.md, its
headline claims checked against our intervals (reports.paper).

With `--detector ad2 --fallback brake|hold|lidar` every configuration is also run gated, and
gate_FALLBACK.md / .csv put DS, P, R and collisions without the gate beside those with it, with a
bar chart gate_FALLBACK_ds.png; the ungated runs already in the folder are reused, not rerun.
`--preset benign` drives the agents unattacked under four lightings with AD² watching (no fallback) and writes
benign.md / .csv and benign_ds.png (reports.benign): each shifted light beside noon, with the gate's false alarms.
`--video` records run.mp4 in the folder of every run the sweep runs (finished runs are not redone for it).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import nullcontext
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from attacks import ATTACKS
from core.cli import Parser, UsageError, fail, writable_dir
from core.io import atomic_write_text
from gate.rule import GATE_RULE
from reports.video import VideoError
from testbed.route import add_video_arguments, check_video_arguments
from testbed.runspec import FALLBACK_MODES, WHITE_BOX, RunSpec, add_run_arguments, build_attack, slug, spec_from_args

PROG = "python -m testbed.sweep"


def paper_grid() -> list[dict]:
    """The 19 attack configurations of the paper (no attack first)."""
    grid = [{"attack": "none", "interval": 1}]
    grid += [{"attack": "poltergeist", "interval": d} for d in (1, 4, 11)]
    grid += [{"attack": "snal", "epsilon": e, "interval": d} for e in (4, 8) for d in (1, 4, 11)]
    grid += [{"attack": "esia", "severity": s, "interval": d} for s in ("low", "med", "high") for d in (1, 4, 11)]
    return grid


def mini_grid() -> list[dict]:
    """Two configurations, for tests and quick checks."""
    return [{"attack": "none", "interval": 1}, {"attack": "esia", "severity": "high", "interval": 4}]


def clean_grid() -> list[dict]:
    """No attack only: false alarms and the gate's cost on clean driving, over several seeds."""
    return [{"attack": "none", "interval": 1}]


GATED_START = 1500  # the gate's study attacks from here: the car is driving (from frame 0 every fallback drives the same run)


def gated_grid() -> list[dict]:
    """The gate's study: no attack, and each attack continuous from GATED_START, the adaptive attacker included."""
    grid = [{"attack": "none", "interval": 1}]
    attacks = [{"attack": "poltergeist"}, {"attack": "snal", "epsilon": 8}, {"attack": "esia", "severity": "high"}, {"attack": "adaptive", "epsilon": 8}]
    return grid + [{**a, "interval": 1, "attack_start": GATED_START} for a in attacks]


def gated_hold_grid() -> list[dict]:
    """The gate's study for `hold`: gated_grid and the three black-box attacks on every 2nd and 4th frame (does an
    attack between clean frames slip past a fallback that drives on the last clean one?)."""
    grid = gated_grid()
    periodic = [c for c in grid[1:] if c["attack"] != "adaptive"]
    return grid + [{**c, "interval": d} for d in (2, 4) for c in periodic]


def benign_grid() -> list[dict]:
    """The benign-shift study: no attack, under noon, morning, overcast and dusk (the light no detector trained on)."""
    from reports.benign import LIGHTINGS

    return [{"attack": "none", "interval": 1, "lighting": name} for name in LIGHTINGS]


PRESETS = {
    "paper": paper_grid,
    "mini": mini_grid,
    "clean": clean_grid,
    "leaderboard": clean_grid,
    "benign": benign_grid,
    "gated": gated_grid,
    "gated_hold": gated_hold_grid,
}
HELD_OUT_ROUTES = [f"seed{n}/route0" for n in (1000, 1001, 1002)]
LEADERBOARD_ROUTES = ",".join([f"town1/route{k}" for k in range(10)] + HELD_OUT_ROUTES)
# what a preset runs unless --agents / --routes / --seeds say otherwise
PRESET_DEFAULTS = {
    "leaderboard": {"agents": "fuser,safety,expert", "routes": LEADERBOARD_ROUTES, "seeds": "0,1,2"},
    # watched by AD² without a fallback (the drive is the agent's own): 3 agents x 4 routes x 4 lightings x 3 seeds = 144 runs
    "benign": {"agents": "expert,fuser,safety", "routes": ",".join(["town1/route0", *HELD_OUT_ROUTES]), "seeds": "0,1,2", "detector": "ad2"},
    "gated": {"seeds": "0,1"},  # the published gate study: two seeds (64 runs each) fit the two cores' days; more is --seeds
    "gated_hold": {"seeds": "0,1"},
}
DEFAULTS = {"agents": "fuser,safety", "routes": "town1/route0", "seeds": "0", "detector": "none"}


def run_name(spec: RunSpec, agent_name: str | None = None) -> str:
    """The run's folder name, e.g. fuser_snal_eps8_d4_s0 (fuser-ad2-brake_... gated), from the agent's name (never its path)."""
    gate = "".join(f"-{slug(v)}" for v in (spec.detector, spec.fallback) if v != "none")
    parts = [slug(agent_name or spec.agent) + gate, spec.attack if spec.attack in ATTACKS else slug(spec.attack)]
    if spec.attack in ("snal", *WHITE_BOX):
        parts.append(f"eps{spec.epsilon}")
    if spec.attack == "esia":
        parts.append(spec.severity)
    if spec.attack != "none":
        parts.append(f"d{spec.interval}")
        if spec.attack_start:  # a grid may start the attack mid-route
            parts.append(f"from{spec.attack_start}")
    if spec.lighting != RunSpec.lighting:
        parts.append(spec.lighting)
    if spec.exposure != RunSpec.exposure:
        parts.append(f"exposure{spec.exposure:g}")
    if spec.camera_noise != RunSpec.camera_noise:
        parts.append(f"noise{spec.camera_noise:g}")
    if (spec.width, spec.height) != (RunSpec.width, RunSpec.height):
        parts.append(f"{spec.width}x{spec.height}")
    if spec.blank_cameras:
        parts.append("blank")
    if spec.challenge:
        parts.append(f"challenge{spec.challenge:g}")
    if spec.lidar_check:
        parts.append("lidarcheck")
    return "_".join(parts) + f"_s{spec.seed}"


def run_folder(out: Path, spec: RunSpec, *, agent_name: str, per_route: bool) -> Path:
    """out/NAME, or out/TOWN-ROUTE/NAME when the sweep drives several routes."""
    return out / slug(spec.route.replace("/", "-")) / run_name(spec, agent_name) if per_route else out / run_name(spec, agent_name)


def parse_seeds(text: str) -> list[int]:
    """'0,1,2' -> [0, 1, 2]; UsageError naming --seeds on anything else."""
    try:
        seeds = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        seeds = []
    if not seeds or any(v < 0 for v in seeds):
        raise UsageError(f"--seeds must be comma-separated non-negative integers, e.g. 0,1,2; got {text!r}")
    return seeds


def load_grid(path: str) -> list[dict]:
    """A custom grid from a JSON file: a list of configurations in the presets' keys (the run options marked grid), e.g.
    [{"attack": "none"}, {"attack": "my_attack.py:Blackout", "interval": 4}]; UsageError naming the problem."""
    try:
        grid = json.loads(Path(path).read_text())
    except OSError as e:
        raise UsageError(f"--grid file {path!r} cannot be read ({e.strerror})") from None
    except ValueError as e:
        raise UsageError(f"--grid file {path!r} is not valid JSON ({e})") from None
    if not isinstance(grid, list) or not grid or not all(isinstance(c, dict) for c in grid):
        raise UsageError(f"--grid file {path!r} must hold a non-empty JSON list of configurations (objects)")
    keys = RunSpec.options("grid")
    for i, cfg in enumerate(grid):
        if "attack" not in cfg:
            raise UsageError(f"--grid configuration {i} has no 'attack' (use \"none\" for the clean run)")
        for key, value in cfg.items():
            kind = keys.get(key)
            if kind is None:
                raise UsageError(f"--grid configuration {i}: unknown key {key!r}; valid: {', '.join(keys)}")
            if kind is float and type(value) is int:
                cfg[key] = value = float(value)
            if not isinstance(value, kind) or isinstance(value, bool):
                raise UsageError(f"--grid configuration {i}: {key!r} must be {kind.__name__}, got {value!r}")
    return grid


def parse_intervals(text: str) -> set[int]:
    """'4,11' -> {4, 11}; UsageError naming --intervals on anything else."""
    try:
        keep = {int(v) for v in text.split(",") if v.strip()}
    except ValueError:
        keep = set()
    if not keep or min(keep) < 1:
        raise UsageError(f"--intervals must be comma-separated attack intervals >= 1, e.g. 4,11; got {text!r}")
    return keep


TEMPORARY = re.compile(r"^\..+\.[A-Za-z0-9_]{8}(\.tmp|\.png|\.npz|\.safetensors|\.pt|\.mp4)$")  # core.io.atomic_path's names


def remove_stale_temporaries(folders: list[Path]) -> int:
    """Delete the temporary files an interrupted atomic write left behind (a kill -9 cannot clean up); returns how many."""
    n = 0
    for folder in folders:
        if folder.is_dir():
            for path in folder.iterdir():
                if path.is_file() and TEMPORARY.match(path.name):
                    path.unlink()
                    n += 1
    return n


FAILED_STATUSES = ("agent_error", "agent_timeout", "attack_error", "detector_error", "interrupted")  # redone on a rerun
SWEEP_LOG = "sweep_log.jsonl"
ERROR_FILE = "error.txt"


def finished(folder: Path) -> bool:
    """Whether a run folder holds a complete result (a truncated or unreadable result.json does not count)."""
    try:
        json.loads((folder / "result.json").read_text())
        return True
    except (OSError, ValueError):
        return False


def failed(folder: Path) -> bool:
    """Whether a run's last attempt failed: its agent raised or timed out, or its worker crashed (error.txt)."""
    if (folder / ERROR_FILE).exists():
        return True
    try:
        return json.loads((folder / "result.json").read_text()).get("status") in FAILED_STATUSES
    except (OSError, ValueError):
        return False


def to_run(folder: Path) -> bool:
    """Missing and failed runs are (re)done; finished ones are kept."""
    return not finished(folder) or failed(folder)


def note_failure(folder: Path, message: str) -> None:
    """error.txt for a run whose worker died before it could write one (a worker that raised wrote its traceback)."""
    if not (folder / ERROR_FILE).exists():
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(folder / ERROR_FILE, message + "\n")


def run_one(spec: RunSpec, folder: str, video_every: int = 0) -> str:
    """One closed-loop run into `folder` (a worker process); with `video_every` > 0 also its run.mp4."""
    import torch

    torch.set_num_threads(1)
    from sim.runner import run_route
    from testbed.route import run_video, write_run

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    (out / ERROR_FILE).unlink(missing_ok=True)
    try:
        route = spec.routes()[0]
        with run_video(out, route.name, camera_shape=(spec.height, spec.width), every=video_every) if video_every else nullcontext() as video:
            log = run_route(
                spec.make_agent(),
                route,
                spec.seed,
                config=spec.sim_config(),
                progress=False,
                detector=spec.make_detector(),
                watch_rule=GATE_RULE,
                video=video,
                agent_timeout=spec.agent_timeout,
                spec=spec.record(route.name),
            )
        write_run(out, log)
    except Exception:
        (out / "result.json").unlink(missing_ok=True)  # a result from an earlier attempt must not pass for this one
        atomic_write_text(out / ERROR_FILE, traceback.format_exc())
        raise
    r = log.result
    if r["status"] in FAILED_STATUSES:
        error = r.get(f"{log.failed}_error", {})
        atomic_write_text(
            out / ERROR_FILE,
            f"{r['status']} at frame {error.get('frame', r['frames'])}: {error.get('type', '')}: {error.get('message', '')}\n\n" + (log.user_traceback or ""),
        )
    return folder


def run_local(todo: list[tuple[RunSpec, str]], workers: int, video_every: int) -> None:
    """The runs on a local process pool, with a progress bar; a failed run leaves its error.txt."""
    with ProcessPoolExecutor(max_workers=workers) as pool, tqdm(total=len(todo), desc="sweep", unit="run") as bar:
        futs = {pool.submit(run_one, spec, f, video_every): f for spec, f in todo}
        for fut in as_completed(futs):
            try:
                fut.result()
            except Exception as e:  # noqa: BLE001 - one broken run must not stop the sweep; it is redone on a rerun
                note_failure(Path(futs[fut]), f"{type(e).__name__}: {e}")  # a dead worker could not write it itself
                tqdm.write(f"{PROG}: run {Path(futs[fut]).name} failed ({type(e).__name__}: {e}); the other runs go on")
            bar.update(1)


def run_guarded(spec: RunSpec, folder: str, video_every: int) -> str | None:
    """run_one, with its failure returned as a message instead of raised (so one ray.get gathers every run)."""
    try:
        run_one(spec, folder, video_every)
        return None
    except Exception as e:  # noqa: BLE001 - the sweep reports it and goes on
        return f"{type(e).__name__}: {e}"


def import_ray():
    """Ray, an optional extra, or a UsageError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise UsageError("--backend ray needs Ray, an optional extra: pip install '.[ray]'") from None
    return ray


def run_ray(todo: list[tuple[RunSpec, str]], address: str | None, video_every: int) -> None:
    """The runs as Ray tasks, one CPU each, gathered by one ray.get; a failed run leaves its error.txt.

    Joins the cluster at `address`, or the Ray instance this process already started, or starts a local one."""
    ray = import_ray()
    started = not ray.is_initialized()
    if started:
        if address is None:  # Ray runs its workers at nice 15, as background work; here they are the job
            os.environ.setdefault("RAY_worker_niceness", "0")
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(run_guarded)
        refs = [task.remote(spec, folder, video_every) for spec, folder in todo]
        try:
            errors = ray.get(refs)
        except ray.exceptions.RayError as e:  # a worker died: the runs without a result are the failed ones
            errors = [None if finished(Path(folder)) else f"{type(e).__name__}: {e}" for _, folder in todo]
    finally:
        if started:
            ray.shutdown()
    for (_, folder), error in zip(todo, errors):
        if error is not None:
            note_failure(Path(folder), error)
            print(f"{PROG}: run {Path(folder).name} failed ({error.splitlines()[0]}); the other runs went on", file=sys.stderr)


def parse_args(argv=None) -> argparse.Namespace:
    """The command line, with what the preset runs unless --agents, --routes, --seeds or --detector say otherwise."""
    p = Parser(
        prog=PROG,
        description="Run the paper's attack grid for the learned agents and write its tables and figure. "
        "Each run's folder names its agent, its grid configuration, a camera size other than 160x96 or blank cameras, and its seed.",
    )
    p.add_argument("--preset", default="paper", choices=tuple(PRESETS))
    p.add_argument(
        "--grid",
        default=None,
        metavar="FILE.json",
        help=f"a custom grid instead of the preset: a JSON list of configurations in the presets' keys ({', '.join(RunSpec.options('grid'))}); "
        "attack may be path/to/file.py:Class",
    )
    p.add_argument("--agents", default=None, help="comma-separated agents (default fuser,safety; the leaderboard and benign presets add expert)")
    p.add_argument(
        "--routes",
        "--route",
        dest="routes",
        default=None,
        help="comma-separated routes, e.g. town1/route0,town1/route1 (default town1/route0; the leaderboard preset: town1/route0-9 "
        "and route0 of the held-out towns seed1000-1002; the benign preset: town1/route0 and those three); tables aggregate over routes and seeds",
    )
    add_run_arguments(p, mark="sweep")  # the same for every run: traffic, camera size, blank cameras
    p.add_argument(
        "--seeds", default=None, help="comma-separated seeds, e.g. 0,1,2 (default 0; the leaderboard and benign presets 0,1,2, the gated presets 0,1)"
    )
    p.add_argument("--intervals", default=None, help="run only the attacks at these intervals d, e.g. 1 or 4,11 (the no-attack run is kept)")
    p.add_argument("--workers", type=int, default=2, help="local processes (the local backend)")
    p.add_argument("--backend", default="local", choices=("local", "ray"), help="local: a process pool here; ray: one Ray task per run")
    p.add_argument("--address", default=None, help="with --backend ray: the cluster to join, e.g. HEAD_IP:6379 (default: a local instance)")
    p.add_argument(
        "--detector", default=None, help="attack detector: none, ad2 or path/to/file.py:Class (alone it only watches; default none, the benign preset ad2)"
    )
    p.add_argument(
        "--fallback",
        default="none",
        choices=FALLBACK_MODES,
        help="with --detector: also run every configuration gated, and tabulate it beside the ungated runs",
    )
    p.add_argument("--out", default=None, help="sweep folder (default runs/sweep_PRESET)")
    add_video_arguments(p)
    args = p.parse_args(argv)
    for key, value in (DEFAULTS | PRESET_DEFAULTS.get(args.preset, {})).items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    return args


@dataclass(frozen=True)
class Plan:
    """A checked sweep: its options, its folder, each run's spec and folder, and whether it drives several routes."""

    args: argparse.Namespace
    out: Path
    jobs: list[tuple[RunSpec, str]]
    several_routes: bool


def make_plan(args: argparse.Namespace) -> Plan:
    """The options checked into the runs to make, failing fast before any run: UsageError (or the agent's, detector's or
    video's load error) naming the first problem."""
    base = spec_from_args(args, "sweep", route=args.routes)
    base.routes()
    routes = base.route_names()
    agents = [a.strip() for a in args.agents.split(",") if a.strip()]
    if not agents:
        raise UsageError(f"--agents names no agent (got {args.agents!r}); valid: fuser, safety, expert or path/to/file.py:Class")
    names = {a: getattr(replace(base, agent=a).make_agent(), "name", a) for a in agents}  # fail fast on unknown agents or missing weights
    seeds = parse_seeds(args.seeds)
    if args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    if args.backend == "ray":
        import_ray()
    elif args.address is not None:
        raise UsageError("--address is for --backend ray")
    grid = load_grid(args.grid) if args.grid else PRESETS[args.preset]()
    if args.intervals is not None:
        keep = parse_intervals(args.intervals)
        grid = [cfg for cfg in grid if cfg["attack"] == "none" or cfg.get("interval", 1) in keep]
    specs = [replace(base, agent=agent, route=route, seed=seed, **cfg) for agent in agents for route in routes for cfg in grid for seed in seeds]
    specs = with_gate(specs, replace(base, detector=args.detector, fallback=args.fallback))
    for spec in specs:
        spec.check()
    for name in sorted({spec.attack for spec in specs}):  # fail fast on an unknown or broken attack
        build_attack(name)
    out = writable_dir(Path(args.out or (f"runs/sweep_{Path(args.grid).stem}" if args.grid else f"runs/sweep_{args.preset}")))
    check_video_arguments(args, out)
    jobs = [(spec, str(run_folder(out, spec, agent_name=names[spec.agent], per_route=len(routes) > 1))) for spec in specs]
    folders = [f for _, f in jobs]
    twice = sorted({Path(f).name for f in folders if folders.count(f) > 1})
    if twice:  # the same agent, route, configuration and seed given twice (or two agents of one name)
        raise UsageError(
            f"{len(twice)} runs would be made twice into one folder ({', '.join(twice[:3])}{', ...' if len(twice) > 3 else ''}): "
            "give each agent, route, seed and grid configuration once"
        )
    return Plan(args, out, jobs, len(routes) > 1)


def with_gate(specs: list[RunSpec], watched: RunSpec) -> list[RunSpec]:
    """The specs watched by `watched`'s detector (the gated ones after the ungated when it has a fallback); as they are
    without a detector. Fails fast on a detector that does not load."""
    watched.check()
    if watched.detector == "none":
        return specs
    if watched.make_detector() is None:  # the gate loads its detector itself
        watched.make_agent()
    gated = [replace(spec, detector=watched.detector, fallback=watched.fallback) for spec in specs]
    return gated if watched.fallback == "none" else specs + gated


def run_grid(plan: Plan, command: list[str]) -> tuple[list[tuple[RunSpec, str]], float]:
    """The plan's missing and failed runs, made locally or on Ray, and `command` logged in sweep_log.jsonl with its
    start and wall time; returns the runs it made and the wall time."""
    args, out, jobs = plan.args, plan.out, plan.jobs
    todo = [j for j in jobs if to_run(Path(j[1]))]
    retried = sum(finished(Path(f)) or (Path(f) / ERROR_FILE).exists() for _, f in todo)
    print(
        f"{len(jobs) - len(todo)} of {len(jobs)} runs already finished in {out}; running {len(todo)} ({retried} failed before) "
        f"on {args.workers if args.backend == 'local' else 'Ray'} workers"
    )
    t0 = time.perf_counter()
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    removed = remove_stale_temporaries([out, *(Path(f) for _, f in jobs)])
    if removed:
        print(f"removed {removed} temporary files left by an interrupted run")
    video_every = args.video_every if args.video else 0
    if args.backend == "ray":
        print(f"{len(todo)} runs submitted to Ray ({args.address or 'a local instance'}); the tables follow when all are done")
        run_ray(todo, args.address, video_every)
    else:
        run_local(todo, args.workers, video_every)
    wall = time.perf_counter() - t0
    log = {"command": " ".join([PROG, *command]), "started": started, "wall_seconds": round(wall, 1), "runs": len(todo)}
    log["workers"] = args.workers if args.backend == "local" else None
    with open(out / SWEEP_LOG, "a") as f:  # how the folder was made: each invocation's command, start and wall time
        f.write(json.dumps(log) + "\n")
    return todo, wall


def finished_results(jobs: list[tuple[RunSpec, str]]) -> tuple[list[dict], list[tuple[dict, dict]], list[str]]:
    """The finished runs' results, those with a trace beside theirs (for Figure 4), and the runs' folders."""
    results, with_traces, done = [], [], []
    for *_, folder in jobs:
        if not finished(Path(folder)):
            continue
        r = json.loads((Path(folder) / "result.json").read_text())
        results.append(r)
        done.append(folder)
        trace = Path(folder) / "trace.npz"
        if trace.is_file():  # a run copied back from a published study has no trace (Figure 4 leaves it out)
            with np.load(trace) as z:
                with_traces.append((r, {k: z[k] for k in z.files}))
    return results, with_traces, done


def write_reports(plan: Plan, results: list[dict], with_traces: list[tuple[dict, dict]]) -> list[Path]:
    """The preset's tables and figures of the ungated runs, and with a fallback the gate's table over every run in the
    folder; returns the paths to announce."""
    from reports.benign import benign_figure, write_benign
    from reports.leaderboard import write_leaderboard
    from reports.paper import write_paper_comparison
    from reports.sweep import figure4, gate_figure, write_gate_table, write_tables

    args, out = plan.args, plan.out
    plain_results = [r for r in results if r.get("fallback", "none") == "none"]  # the paper's tables: the agents on their own
    plain = [(r, t) for r, t in with_traces if r.get("fallback", "none") == "none"]  # those with traces, for Figure 4
    if args.preset == "leaderboard" and not args.grid:
        written = [write_leaderboard(plain_results, out)] if plain_results else []
    elif args.preset == "benign" and not args.grid:
        written = [write_benign(plain_results, out), out / "benign.csv", out / "benign_ds.png"] if plain_results else []
        if plain_results:
            benign_figure(plain_results, out / "benign_ds.png")
    else:
        written = write_tables(plain_results, out) if plain_results else []
        if plain:
            figure4(plain, out / "figure4_lane_deviation.png")
            written.append(out / "figure4_lane_deviation.png")
        if plan.several_routes and plain_results:
            written.append(write_leaderboard(plain_results, out))
        if any(r["agent"] in ("fuser", "safety") for r in plain_results):  # the paper's agents: its Tables 2-4 beside ours, its claims
            written += write_paper_comparison(plain_results, out)
    if args.fallback != "none":  # every run in the folder, so sweeps over different grids or seeds add up
        everything = [json.loads((f.parent / "result.json").read_text()) for f in sorted(out.glob("**/result.json")) if finished(f.parent)]
        table = write_gate_table(everything, args.fallback, out)
        if table is not None:
            gate_figure(everything, args.fallback, out / f"gate_{args.fallback}_ds.png")
            written += [table, out / f"gate_{args.fallback}_ds.png"]
    return written


def report_failures(jobs: list[tuple[RunSpec, str]]) -> int:
    """The failed runs' error.txt named on stderr and exit status 1, or 0 when every run finished."""
    broken = [Path(f) for _, f in jobs if failed(Path(f))]
    if not broken:
        return 0
    crashed = sum(not finished(f) for f in broken)
    print(
        f"{PROG}: {len(broken)} of {len(jobs)} runs failed ({crashed} without a result, left out of the tables; the others are marked "
        f"in them); rerun the same command to redo only those. Their messages:",
        file=sys.stderr,
    )
    for folder in broken:
        print(f"  {folder / ERROR_FILE}", file=sys.stderr)
    return 1


def main(argv=None) -> int:
    """The sweep: its options checked into a plan, its missing and failed runs made, then its tables and figures.
    Exit status 0 when every run finished, 1 when one failed or none did, 2 on a usage error."""
    args = parse_args(argv)
    from agents.registry import AgentLoadError
    from detectors import DetectorLoadError

    try:
        plan = make_plan(args)
    except (ValueError, UsageError, AgentLoadError, DetectorLoadError, VideoError) as e:
        return fail(PROG, str(e))
    todo, wall = run_grid(plan, sys.argv[1:] if argv is None else argv)
    results, with_traces, done = finished_results(plan.jobs)
    if not results:
        print(f"{PROG}: no run finished; nothing to tabulate", file=sys.stderr)
        return 1
    written = write_reports(plan, results, with_traces)
    ran = {folder for _, folder in todo}
    fresh = sum(r["sim_seconds"] for r, folder in zip(results, done) if folder in ran)
    print(f"{len(todo)} runs in {wall / 60:.1f} min: {fresh / max(wall, 1e-9):.1f} simulated s per wall-clock s")
    for path in written:
        print(f"wrote {path}")
    return report_failures(plan.jobs)


if __name__ == "__main__":
    sys.exit(main())
