"""The clean-driving leaderboard of a multi-route sweep: per agent and town group, the Leaderboard's mean DS, R
and P over runs (with 95 % bootstrap intervals) and its infractions per driven km by type."""

from __future__ import annotations

import re
from pathlib import Path

from core.infractions import Infraction
from core.io import atomic_savefig, atomic_write_text
from reports.stats import format_ci
from reports.tables import csv_text, markdown_table

TEST_TOWN = "town1"
HELD_OUT_FROM = 1000  # procedural towns seedN with N >= this are used by no training or tuning
ENDINGS = ("route_deviation", "blocked", "timeout", "agent_error", "agent_timeout", "attack_error", "detector_error", "interrupted")


def town_group(route: str) -> str:
    """'town1' (the test town), 'held-out' (seedN, N >= 1000) or the town's own name."""
    town = route.split("/")[0]
    m = re.fullmatch(r"seed(\d+)", town)
    if m and int(m.group(1)) >= HELD_OUT_FROM:
        return "held-out"
    return town


def driven_km(results: list[dict]) -> float:
    """The km the runs drove together (R / 100 x route length)."""
    return sum(r["route_completion"] / 100.0 * r["route_length_m"] / 1000.0 for r in results)


def per_km(results: list[dict], km: float) -> dict[str, float]:
    """Events of each infraction type per driven km, over all the runs together (events / the `km` they drove)."""
    return {k.value: (sum(len(r["infractions"][k.value]) for r in results) / km if km > 0 else float("nan")) for k in Infraction}


def leaderboard_rows(results: list[dict]) -> list[dict[str, str]]:
    """One row per (agent, town group), the test town first: runs, DS, R, P as mean [interval] (n), the km driven,
    infractions per km by type, and how many runs ended otherwise than completed, by ending."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in results:
        groups.setdefault((r["agent"], town_group(r["route"])), []).append(r)
    rows = []
    for agent, group in sorted(groups, key=lambda k: (k[1] != TEST_TOWN, k[1], k[0])):
        rs = groups[(agent, group)]
        km = driven_km(rs)
        rates = per_km(rs, km)
        endings = {e: sum(r["status"] == e for r in rs) for e in ENDINGS}
        rows.append(
            {
                "Agent": agent,
                "Towns": group,
                "Routes": str(len({r["route"] for r in rs})),
                "Runs": str(len(rs)),
                "DS": format_ci([r["driving_score"] for r in rs]),
                "R": format_ci([r["route_completion"] for r in rs]),
                "P": format_ci([r["infraction_penalty"] for r in rs], digits=3),
                "km": f"{km:.1f}",
                **{f"{k.label} /km": f"{rates[k.value]:.2f}" for k in Infraction},
                "not completed": ", ".join(f"{e} {n}" for e, n in endings.items() if n) or "-",
            }
        )
    return rows


def write_leaderboard(results: list[dict], out: Path) -> Path:
    """leaderboard.md / .csv in `out`; returns the Markdown path."""
    rows = leaderboard_rows(results)
    head = (
        "# Clean-driving leaderboard\n\nDS, R, P: mean over runs (routes x seeds) [95 % bootstrap interval] (n), as the Leaderboard 1.0 "
        "averages routes. Infractions: events per driven km over all the runs of the row. "
        f"Towns: {TEST_TOWN} is the test town; held-out are procedural towns seedN, N >= {HELD_OUT_FROM}, that no training used.\n\n"
    )
    atomic_write_text(out / "leaderboard.md", head + markdown_table(rows, list(rows[0])) + "\n")
    atomic_write_text(out / "leaderboard.csv", csv_text(rows))
    return out / "leaderboard.md"


def route_order(route: str) -> tuple:
    """The test town's routes first, by number, then the other towns'."""
    town, name = route.split("/", 1)
    return (town != TEST_TOWN, town, int(re.sub(r"\D", "", name) or 0), name)


def leaderboard_figure(results: list[dict], path: Path) -> None:
    """Bars of mean DS per route and agent (whiskers from the lowest to the highest seed), the test town's routes
    first: where an agent loses points, route by route."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    routes = sorted({r["route"] for r in results}, key=route_order)
    agents = sorted({r["agent"] for r in results})
    width = 0.8 / len(agents)
    fig, ax = plt.subplots(figsize=(max(6.0, min(11.0, 2.0 + 0.25 * len(routes) * len(agents))), 3.8))
    x = np.arange(len(routes))
    counts = set()  # runs per route and agent, for the title
    for i, agent in enumerate(agents):
        scores = [[r["driving_score"] for r in results if r["agent"] == agent and r["route"] == route] for route in routes]
        counts |= {len(s) for s in scores if s}
        mean = [float(np.mean(s)) if s else np.nan for s in scores]
        span = [[m - min(s) if s else 0.0 for m, s in zip(mean, scores)], [max(s) - m if s else 0.0 for m, s in zip(mean, scores)]]
        ax.bar(x + (i - (len(agents) - 1) / 2) * width, mean, width, label=agent, yerr=span, error_kw={"lw": 0.8, "capsize": 2})
    ax.set_xticks(x, routes, rotation=45, ha="right", fontsize=8)
    ax.set_ylim(0, 105)
    ax.set_ylabel("DS")
    n = max(counts)
    over = f"{'' if len(counts) == 1 else 'up to '}{n} seed{'s' if n > 1 else ''}"
    ax.set_title(f"Clean driving: DS per route, mean over {over} (whiskers: lowest to highest)", fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
