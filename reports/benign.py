"""The benign-shift study: the agents driving unattacked under light other than noon, each shifted cell beside its
noon twin, and how often the gate's alarm rule would have fired on those clean drives (a watched run's `watch`, so
the table needs no traces). Per agent, town group (the test town; the held-out towns pooled) and lighting."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from core.io import atomic_savefig, atomic_write_text
from reports.leaderboard import ENDINGS, TEST_TOWN, driven_km, town_group
from reports.stats import format_ci, mean_ci
from reports.tables import csv_text, markdown_table

LIGHTINGS = ("noon", "morning", "overcast", "dusk")  # noon first: the light every other is set beside
BASE = "noon"
COLUMNS = ("Agent", "Detector", "Towns", "Lighting", "Runs", "DS", "ΔDS vs noon", "R", "P", "km", "infractions /km", "false alarms /km", "not completed")
COLOURS = {"noon": "#e9b949", "morning": "#e5793b", "overcast": "#8d99ae", "dusk": "#4b3f72"}
NOT_RUN = "not run"

Key = tuple[str, str, str]  # (agent, detector, town group): the lightings of one key are set side by side


def lighting_of(r: dict) -> str:
    """The light a run was driven under (a record made before lightings existed drove at noon)."""
    return (r.get("spec") or {}).get("lighting", BASE)


def benign_runs(results: list[dict]) -> list[dict]:
    """The runs the study reads: unattacked, without a fallback (a watching detector cannot change the drive)."""
    return [r for r in results if r["attack"]["name"] == "none" and r.get("fallback", "none") == "none"]


def key_of(r: dict) -> Key:
    """A run's (agent, detector, town group)."""
    return (r["agent"], r.get("detector", "none"), town_group(r["route"]))


def cells(results: list[dict]) -> dict[Key, dict[str, list[dict]]]:
    """The study's runs by (agent, detector, town group), then by lighting; the test town's groups first."""
    out: dict[Key, dict[str, list[dict]]] = {}
    for r in benign_runs(results):
        out.setdefault(key_of(r), {}).setdefault(lighting_of(r), []).append(r)
    return dict(sorted(out.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2] != TEST_TOWN, kv[0][2])))


def lightings(by_light: dict[str, list[dict]]) -> list[str]:
    """The study's four lightings in order, then any other a run was driven under."""
    return [*LIGHTINGS, *sorted(set(by_light) - set(LIGHTINGS))]


def noon_pairs(runs: list[dict], noon: list[dict]) -> list[tuple[dict, dict]]:
    """Each run with its noon twin: the run of the same route and seed at noon (runs without one are left out)."""
    twins = {(r["route"], r["seed"]): r for r in noon}
    return [(r, twins[(r["route"], r["seed"])]) for r in runs if (r["route"], r["seed"]) in twins]


def infractions_per_km(runs: list[dict], km: float) -> float | None:
    """Infractions of every type over the km the runs drove together (None when they drove none)."""
    events = sum(len(v) for r in runs for v in r["infractions"].values())
    return events / km if km > 0 else None


def false_alarms(runs: list[dict]) -> tuple[int, float] | None:
    """(onsets, km) of the gate's rule over the watched runs (those with `watch`); None when none was watched."""
    watched = [r for r in runs if "watch" in r]
    if not watched:
        return None
    return sum(len(r["watch"]["onsets"]) for r in watched), driven_km(watched)


def false_alarm_text(counted: tuple[int, float] | None) -> str:
    """'0.25 (3 in 12.0 km)'; '-' when no run was watched."""
    if counted is None:
        return "-"
    n, km = counted
    return f"{n / km:.2f} ({n} in {km:.1f} km)" if km > 0 else f"- ({n} in 0.0 km)"


def delta_text(runs: list[dict], noon: list[dict]) -> str:
    """The mean over runs of DS minus the noon twin's, with its interval and the pairs as n."""
    pairs = noon_pairs(runs, noon)
    if not pairs:
        return "no noon twin"
    return format_ci([r["driving_score"] - twin["driving_score"] for r, twin in pairs])


def cell_row(key: Key, light: str, runs: list[dict], noon: list[dict]) -> dict[str, str]:
    """One table row: a cell's runs under one light, beside its noon twin."""
    agent, detector, towns = key
    row = {"Agent": agent, "Detector": detector, "Towns": towns, "Lighting": light, "Runs": str(len(runs))}
    if not runs:
        return {**row, **{c: "-" for c in COLUMNS[5:]}, "DS": NOT_RUN}
    km = driven_km(runs)
    rate = infractions_per_km(runs, km)
    endings = {e: sum(r["status"] == e for r in runs) for e in ENDINGS}
    return {
        **row,
        "DS": format_ci([r["driving_score"] for r in runs]),
        "ΔDS vs noon": "-" if light == BASE else delta_text(runs, noon),
        "R": f"{np.mean([r['route_completion'] for r in runs]):.2f}",
        "P": f"{np.mean([r['infraction_penalty'] for r in runs]):.3f}",
        "km": f"{km:.1f}",
        "infractions /km": "-" if rate is None else f"{rate:.2f}",
        "false alarms /km": false_alarm_text(false_alarms(runs)),
        "not completed": ", ".join(f"{e} {n}" for e, n in endings.items() if n) or "-",
    }


def benign_rows(results: list[dict]) -> list[dict[str, str]]:
    """One row per agent, detector, town group and lighting, noon first in each group and a light without runs
    marked `not run` (a partial study shows its gaps)."""
    rows = []
    for key, by_light in cells(results).items():
        noon = by_light.get(BASE, [])
        rows += [cell_row(key, light, by_light.get(light, []), noon) for light in lightings(by_light)]
    return rows


def rule_text(results: list[dict]) -> str:
    """The alarm rule the watched runs recorded, in words ('2 of 5 frames at attack probability >= 0.999')."""
    rules = sorted({tuple(r["watch"]["rule"][k] for k in ("confirm", "window", "threshold")) for r in benign_runs(results) if "watch" in r})
    return "; ".join(f"{c} of {w} frames at attack probability >= {t:g}" for c, w, t in rules) or "none: no run was watched"


def explanation(results: list[dict]) -> str:
    """What the table's columns mean, for the study's page and its Markdown file."""
    return (
        "Unattacked runs, a detector watching without a fallback (so an alarm cannot change the drive). DS: mean over runs "
        "(routes x seeds) [95 % bootstrap interval] (n). ΔDS vs noon: the mean over runs of a run's DS minus its noon twin's "
        "(the same agent, route and seed at noon), with its interval (n: pairs). R, P: means. Infractions: events of every "
        f"type per driven km. False alarms: onsets of the gate's alarm rule ({rule_text(results)}) per driven km, with the "
        f"onsets and km of the watched runs. Towns: {TEST_TOWN} is the test town; held-out are the procedural towns no "
        "training used, pooled. Dusk is the held-out light that no detector was trained on."
    )


def write_benign(results: list[dict], out: Path) -> Path:
    """benign.md / .csv in `out`; returns the Markdown path."""
    rows = benign_rows(results)
    head = f"# Benign shift\n\n{explanation(results)}\n\n"
    atomic_write_text(out / "benign.md", head + markdown_table(rows, COLUMNS) + "\n")
    atomic_write_text(out / "benign.csv", csv_text(rows))
    return out / "benign.md"


def benign_figure(results: list[dict], path: Path) -> None:
    """Bars of mean DS with its 95 % interval per agent, the lightings side by side, a panel per town group: where
    a shifted light costs an agent points."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_key = cells(results)
    groups = list(dict.fromkeys(k[2] for k in by_key))
    if not groups:
        raise ValueError("no unattacked run without a fallback to draw")
    drivers = list(dict.fromkeys(k[:2] for k in by_key))
    one_detector = len({d for _, d in drivers}) == 1
    lights = list(dict.fromkeys(light for by_light in by_key.values() for light in lightings(by_light)))
    width = 0.8 / len(lights)
    fig, axes = plt.subplots(1, len(groups), figsize=(max(6.0, 1.6 + 1.2 * len(drivers) * len(groups)), 3.8), squeeze=False, sharey=True)
    for ax, group in zip(axes[0], groups):
        counts = set()  # runs per cell of the panel, for its title
        x = np.arange(len(drivers))
        for i, light in enumerate(lights):
            runs = [by_key.get((agent, detector, group), {}).get(light, []) for agent, detector in drivers]
            stats = [mean_ci([r["driving_score"] for r in rs]) if rs else None for rs in runs]
            counts |= {len(rs) for rs in runs if rs}
            mean = [s[0] if s else np.nan for s in stats]
            span = [[s[0] - s[1] if s else 0.0 for s in stats], [s[2] - s[0] if s else 0.0 for s in stats]]
            at = x + (i - (len(lights) - 1) / 2) * width
            ax.bar(at, mean, width, color=COLOURS.get(light), label=light, yerr=span, error_kw={"lw": 0.8, "capsize": 2})
            for xi, s in zip(at, stats):
                if s is None:
                    ax.text(xi, 2, NOT_RUN, rotation=90, fontsize=6, ha="center", va="bottom")
        ax.set_xticks(x, [agent if one_detector else f"{agent}, {detector}" for agent, detector in drivers], fontsize=8)
        n = f"{min(counts)}" if len(counts) == 1 else f"{min(counts)} to {max(counts)}"
        ax.set_title(f"{'held-out towns' if group == 'held-out' else group}: n = {n} runs per cell", fontsize=9)
        ax.set_ylim(0, 105)
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("DS")
    axes[0][-1].legend(fontsize=8, title="lighting", title_fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.suptitle("Benign shift: DS per agent and lighting, mean with 95 % bootstrap interval", fontsize=9)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
