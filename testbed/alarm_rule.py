"""Choose the gate's alarm rule on training-town validation drives, never on town1, and draw the trade-off.

    python -m testbed.alarm_rule [--out runs/alarm_rule] [--png docs/figures/alarm_rule.png] [--workers 2]

It drives `fuser` with AD² watching (no fallback, so the rule cannot change the drive): unattacked through the
validation routes in dense traffic, and under SNAL (eps 8), ESIA (high) and Poltergeist on every d-th frame, d = 1..4,
from frame ATTACK_START for ATTACKED_FRAMES frames. The traces keep AD²'s attack probability per frame, so every rule
(threshold, CONFIRM of WINDOW) is scored offline on the same drives: detection delay (frames from the attack's first
frame to the first alarm) per d, and false-alarm onsets per km on the unattacked drives. The rule written down
before the drives: among the rules with at most FALSE_ALARM_BUDGET onsets per km, the one with the smallest worst
delay over every d and attack, then the fewest false alarms, then the highest threshold. Drives resume: a folder
with a result.json is kept.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.io import atomic_write_json
from gate.rule import GATE_RULE, AlarmRule
from sim.alarms import onset_rows

CLEAN_ROUTES = ("seed2/route3", "town2/route3", "seed17/route0", "seed18/route0")  # the agents' validation routes
ATTACK_ROUTE = "town2/route3"
ATTACKS = (("snal", {"epsilon": 8}), ("esia", {"severity": "high"}), ("poltergeist", {}))
INTERVALS = (1, 2, 3, 4)
ATTACK_START, ATTACKED_FRAMES = 200, 200
THRESHOLDS = (0.9, 0.95, 0.99, 0.995, 0.999)
RULES = ((1, 1), (2, 2), (2, 3), (2, 4), (2, 5), (2, 6), (2, 8), (3, 6), (3, 9))  # (confirm, window)
FALSE_ALARM_BUDGET = 0.25  # onsets per km: half of what a user may tolerate (0.5), for margin on unseen drives


@dataclass(frozen=True)
class Drive:
    """One validation drive: unattacked (attack "none") or attacked every `interval`-th frame from ATTACK_START."""

    route: str
    attack: str = "none"
    interval: int = 1
    seed: int = 0

    @property
    def name(self) -> str:
        kind = "none" if self.attack == "none" else f"{self.attack}_d{self.interval}"
        return f"{self.route.replace('/', '_')}_{kind}_s{self.seed}"


def drives() -> list[Drive]:
    """The unattacked drives, then the attacked ones."""
    return [Drive(r) for r in CLEAN_ROUTES] + [Drive(ATTACK_ROUTE, a, d) for a, _ in ATTACKS for d in INTERVALS]


def run_drive(drive: Drive, out: str) -> str:
    """Drive it (fuser, AD² watching) and write result.json and trace.npz into out/NAME; returns the folder."""
    import torch

    torch.set_num_threads(1)
    from sim.runner import run_route
    from testbed.route import write_run
    from testbed.runspec import RunSpec

    extra = dict(ATTACKS)[drive.attack] if drive.attack != "none" else {}
    start = 0 if drive.attack == "none" else ATTACK_START
    attack = {"attack": drive.attack, "interval": drive.interval, "attack_start": start, **extra}
    spec = RunSpec(agent="fuser", route=drive.route, traffic="dense", detector="ad2", seed=drive.seed, **attack)
    frames = None if drive.attack == "none" else ATTACK_START + ATTACKED_FRAMES
    route = spec.routes()[0]
    agent, detector = spec.make_agent(), spec.make_detector()
    log = run_route(
        agent,
        route,
        spec.seed,
        config=spec.sim_config(),
        progress=False,
        detector=detector,
        watch_rule=GATE_RULE,
        max_frames=frames,
        spec=spec.record(route.name),
    )
    folder = Path(out) / drive.name
    write_run(folder, log)
    return str(folder)


def collect(out: Path, workers: int) -> None:
    """Drive what is missing, `workers` at a time, with a line per finished drive."""
    todo = [d for d in drives() if not (out / d.name / "result.json").exists()]
    print(f"{len(drives()) - len(todo)} of {len(drives())} drives already in {out}; driving {len(todo)}", file=sys.stderr)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for k, folder in enumerate(pool.map(run_drive, todo, [str(out)] * len(todo)), 1):
            print(f"[{k}/{len(todo)}] {folder}", file=sys.stderr)


def onset_delay(attacked: np.ndarray, alarmed: np.ndarray) -> int | None:
    """Frames from the first attacked frame to the first alarm at or after it (None: no alarm)."""
    first = np.flatnonzero(attacked)
    if not len(first):
        return None
    hits = np.flatnonzero(alarmed[first[0] :])
    return int(hits[0]) if len(hits) else None


def score_rules(out: Path) -> list[dict]:
    """Every rule's false alarms per km (unattacked drives) and delays per attack and d (attacked drives)."""
    runs = []
    for d in drives():
        folder = out / d.name
        result = json.loads((folder / "result.json").read_text())
        trace = dict(np.load(folder / "trace.npz"))
        runs.append((d, result, trace))
    km = sum(r["route_completion"] / 100.0 * r["route_length_m"] / 1000.0 for d, r, _ in runs if d.attack == "none")
    table = []
    for threshold in THRESHOLDS:
        for confirm, window in RULES:
            row = {"threshold": threshold, "confirm": confirm, "window": window, "false_alarms": 0, "delays": {}}
            for d, _, t in runs:
                alarmed = AlarmRule(threshold, confirm, window).alarmed(t["attack_p"])
                if d.attack == "none":
                    row["false_alarms"] += len(onset_rows(alarmed))
                else:
                    row["delays"][f"{d.attack} d={d.interval}"] = onset_delay(t["attacked"], alarmed)
            row["false_alarms_per_km"] = round(row["false_alarms"] / km, 3)
            delays = list(row["delays"].values())
            row["worst_delay"] = None if None in delays else max(delays)
            table.append(row)
    return table, km


def choose(table: list[dict]) -> dict:
    """The rule written down before the drives (see the module's docstring)."""
    fit = [r for r in table if r["false_alarms_per_km"] <= FALSE_ALARM_BUDGET and r["worst_delay"] is not None]
    if not fit:
        raise SystemExit("no rule meets the false-alarm budget with every attack detected")
    return min(fit, key=lambda r: (r["worst_delay"], r["false_alarms_per_km"], -r["threshold"]))


def plot(table: list[dict], chosen: dict, km: float, path: Path) -> None:
    """Detection delay at d = 1..4 against false-alarm onsets per km, one panel per d, the chosen rule marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(INTERVALS), figsize=(13, 4.2), sharey=True)
    colours = dict(zip(THRESHOLDS, plt.cm.viridis(np.linspace(0, 0.9, len(THRESHOLDS)))))
    for ax, d in zip(axes, INTERVALS):
        for r in table:
            delays = [v for k, v in r["delays"].items() if k.endswith(f"d={d}")]
            worst = None if None in delays else max(delays)
            y = worst if worst is not None else 45
            ax.scatter(r["false_alarms_per_km"], y, s=18, color=colours[r["threshold"]], marker="o" if worst is not None else "x")
        delays = [v for k, v in chosen["delays"].items() if k.endswith(f"d={d}")]
        ax.scatter(chosen["false_alarms_per_km"], max(delays), s=160, facecolors="none", edgecolors="red", linewidths=2)
        ax.axvline(FALSE_ALARM_BUDGET, color="grey", ls="--", lw=1)
        ax.set_title(f"attack on every {d}{'st' if d == 1 else 'nd' if d == 2 else 'rd' if d == 3 else 'th'} frame", fontsize=10)
        ax.set_xlabel("false-alarm onsets per km")
        ax.set_xscale("symlog", linthresh=0.1)
        ax.set_xlim(left=-0.03)
    axes[0].set_ylabel("worst detection delay (frames; x at 45: missed)")
    handles = [axes[0].scatter([], [], color=c, s=18, label=f"threshold {t}") for t, c in colours.items()]
    label = f"chosen: {chosen['confirm']} of the last {chosen['window']} at {chosen['threshold']}"
    handles.append(axes[0].scatter([], [], s=120, facecolors="none", edgecolors="red", label=label))
    handles.append(axes[0].axvline(np.nan, color="grey", ls="--", lw=1, label=f"budget {FALSE_ALARM_BUDGET} per km"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    fig.suptitle(
        f"The gate's alarm rule on training-town validation drives: fuser, AD², {km:.1f} km unattacked, SNAL / ESIA / Poltergeist from frame {ATTACK_START}",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m testbed.alarm_rule", description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/alarm_rule", help="folder of the validation drives (resumed)")
    p.add_argument("--png", default="docs/figures/alarm_rule.png", help="the trade-off plot")
    p.add_argument("--workers", type=int, default=2, help="drives at a time")
    args = p.parse_args(argv)
    if args.workers < 1:
        p.error("--workers must be at least 1")
    out = Path(args.out)
    collect(out, args.workers)
    table, km = score_rules(out)
    chosen = choose(table)
    atomic_write_json(out / "alarm_rule.json", {"km_unattacked": round(km, 3), "chosen": chosen, "rules": table})
    plot(table, chosen, km, Path(args.png))
    print(
        f"chosen: {chosen['confirm']} of the last {chosen['window']} frames at threshold {chosen['threshold']}: "
        f"{chosen['false_alarms_per_km']} false-alarm onsets per km over {km:.2f} km, worst delay {chosen['worst_delay']} frames "
        f"({out / 'alarm_rule.json'}, {args.png})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
