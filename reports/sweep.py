"""The paper's robustness tables (Tables 2-4 and the appendix's infraction tables) and Figure 4 from sweep results."""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from core.io import atomic_savefig, atomic_write_text  # noqa: E402
from reports.stats import format_ci  # noqa: E402
from reports.tables import criteria_row, csv_text, markdown_table  # noqa: E402

AGENT_NAMES = {"fuser": "Fuser (TransFuser-style)", "safety": "Safety (InterFuser-style)"}


# the world and camera options a grid may change
WORLD_DEFAULTS = {"lighting": "noon", "exposure": 1.0, "camera_noise": 0.0, "challenge": 0.0, "lidar_check": False}


def world(r: dict) -> tuple:
    """A run's world options that differ from the defaults, as (name, value) pairs (empty for the default world)."""
    spec = r.get("spec") or {}
    return tuple((k, spec[k]) for k in WORLD_DEFAULTS if k in spec and spec[k] != WORLD_DEFAULTS[k])


def config_key(r: dict) -> tuple:
    """What makes runs one cell of a table: agent, attack and its parameters, interval and world options (not the
    seed)."""
    a = r["attack"]
    p = a.get("params", {})
    return (r["agent"], a["name"], p.get("epsilon"), p.get("severity"), a.get("interval"), world(r))


def mean_std(values) -> str:
    """'22.37 ± 5.30': the mean and standard deviation over runs, as the gate's tables print them ('100.00' for one run)."""
    v = np.asarray(values, float)
    return f"{v.mean():.2f}" if len(v) == 1 else f"{v.mean():.2f} ± {v.std():.2f}"


def _faults(rs: list[dict]) -> str:
    """' (agent_error x1)' when runs of the cell ended by a plugin's fault or Ctrl-C, else ''."""
    n = {st: sum(r["status"] == st for r in rs) for st in ("agent_error", "agent_timeout", "attack_error", "detector_error", "interrupted")}
    return "".join(f" ({st} x{k})" for st, k in n.items() if k)


def _ldev(rs: list[dict]) -> str:
    """Mean over runs of each run's mean and std of |L_dev|, as 'mean ± std'."""
    return f"{np.mean([r['lane_deviation']['mean_abs'] for r in rs]):.3f} ± {np.mean([r['lane_deviation']['std_abs'] for r in rs]):.3f}"


def summary_rows(results: list[dict], attack: str) -> list[dict[str, str]]:
    """One row per (agent, attack parameters, interval): DS, P and R as means over seeds with 95 % bootstrap
    intervals and n (reports.stats); the no-attack row first."""
    groups: dict[tuple, list[dict]] = {}
    for r in results:
        if r["attack"]["name"] in ("none", attack):
            groups.setdefault(config_key(r), []).append(r)
    rows = []
    for key in sorted(groups, key=_order):
        rs = groups[key]
        agent, name, eps, sev, d, _ = key
        rows.append(
            {
                "Agent": AGENT_NAMES.get(agent, agent),
                "Attack": ("none" if name == "none" else name) + "".join(f", {k.replace('_', ' ')} {v}" for k, v in world(rs[0])),
                "ε (l∞)" if attack == "snal" else "Severity" if attack == "esia" else "": (eps if attack == "snal" else sev if attack == "esia" else "")
                if name != "none"
                else "-",
                "Attack interval d": "-" if name == "none" else str(d),
                "DS": format_ci([r["driving_score"] for r in rs]) + _faults(rs),
                "P": format_ci([r["infraction_penalty"] for r in rs], digits=3),
                "R": format_ci([r["route_completion"] for r in rs]),
                "|L_dev| mean ± std (m)": _ldev(rs),
                "runs": str(len(rs)),
            }
        )
    for row in rows:
        row.pop("", None)
    return rows


def criteria_rows(results: list[dict], attack: str) -> list[dict[str, str]]:
    """Appendix layout: one row per run (seed) of the no-attack and `attack` configurations."""
    rows = []
    for r in sorted(
        (r for r in results if r["attack"]["name"] in ("none", attack)),
        key=lambda r: (config_key(r)[0], config_key(r)[1] != "none", str(config_key(r)[2:]), r["seed"]),
    ):
        rows.append({"Agent": AGENT_NAMES.get(r["agent"], r["agent"]), "Config": config_label(r), "Seed": str(r["seed"]), **criteria_row(r)})
    return rows


def config_label(r: dict) -> str:
    """A run's attack configuration in a few characters, e.g. 'snal 8 d=4' or 'none'."""
    a = r["attack"]
    p = a.get("params", {})
    param = p.get("epsilon") or p.get("severity") or ""
    param = f"{param:g}" if isinstance(param, float) else param  # an epsilon recorded as 8.0 reads 8, as SNAL's does
    label = "none" if a["name"] == "none" else f"{a['name']} {param} d={a['interval']}".replace("  ", " ")
    return label + "".join(f", {v}" if k == "lighting" else f", {k.replace('_', ' ')} {v:g}" for k, v in world(r))


def collisions(r: dict) -> int:
    """Collisions of a run with pedestrians, vehicles and the layout."""
    return sum(len(r["infractions"][k]) for k in ("collisions_pedestrian", "collisions_vehicle", "collisions_layout"))


def _order(key: tuple) -> tuple:
    return (key[0], key[1] != "none", key[1], str(key[2]), str(key[3]), key[4] or 0, len(key[5]), str(key[5]))


def gate_pairs(results: list[dict], fallback: str) -> list[tuple[tuple, list[dict], list[dict]]]:
    """(configuration, ungated runs, runs gated with `fallback`) for every configuration and seed run both ways, in table order."""
    plain: dict[tuple, list[dict]] = {}
    gated: dict[tuple, list[dict]] = {}
    for r in results:
        if r.get("fallback", "none") == "none":
            plain.setdefault(config_key(r), []).append(r)
        elif r["fallback"] == fallback:
            gated.setdefault(config_key(r), []).append(r)
    pairs = []
    for k in sorted(set(plain) & set(gated), key=_order):
        seeds = {r["seed"] for r in plain[k]} & {r["seed"] for r in gated[k]}  # like for like: the seeds run both ways
        if seeds:
            pairs.append((k, [r for r in plain[k] if r["seed"] in seeds], [r for r in gated[k] if r["seed"] in seeds]))
    return pairs


def gate_rows(results: list[dict], fallback: str) -> list[dict[str, str]]:
    """Per configuration (means over seeds): DS, P, R and collisions without the gate and with it, and what the
    gate did: mean detection delay, missed bursts, false alarms per km, time under fallback, attacked frames withheld,
    the share of attacked frames that carried a perturbation and were not flagged (evaded) beside the mean perturbation
    sent (grey levels), and ticks per second."""
    rows = []
    for key, plain, gated in gate_pairs(results, fallback):
        delays = [g["detection_delay"]["mean_frames"] for g in gated if g.get("detection_delay", {}).get("mean_frames") is not None]
        withheld = [g["attacked_frames_withheld"] for g in gated if "attacked_frames_withheld" in g]
        evaded = [g["attacked_frames_unflagged"] for g in gated if "attacked_frames_unflagged" in g]
        sent = [g["attack"]["mean_abs_perturbation"] for g in gated if "mean_abs_perturbation" in g.get("attack", {})]
        dd = [g["detection_delay"] for g in gated]
        rows.append(
            {
                "Agent": AGENT_NAMES.get(key[0], key[0]),
                "Config": config_label(gated[0]),
                "DS": mean_std([r["driving_score"] for r in plain]) + _faults(plain),
                "DS gated": mean_std([r["driving_score"] for r in gated]) + _faults(gated),
                "P": mean_std([r["infraction_penalty"] for r in plain]),
                "P gated": mean_std([r["infraction_penalty"] for r in gated]),
                "R": mean_std([r["route_completion"] for r in plain]),
                "R gated": mean_std([r["route_completion"] for r in gated]),
                "Collisions": mean_std([collisions(r) for r in plain]),
                "Collisions gated": mean_std([collisions(r) for r in gated]),
                "Delay (frames)": f"{np.mean(delays):.2f}" if delays else "-",
                "Missed bursts": "-" if key[1] == "none" else f"{sum(d['missed'] for d in dd)} of {sum(d['bursts'] for d in dd)}",
                "False alarms / km": mean_std([g["false_alarms_per_km"] for g in gated]),
                "Fallback (s)": mean_std([g["fallback_frames"] * 0.05 for g in gated]),
                "Attacked frames withheld": f"{np.mean(withheld):.3f}" if withheld else "-",
                "Evaded": f"{np.mean(evaded):.3f}" if evaded else "-",
                "Mean perturbation": f"{np.mean(sent):.2f}" if sent else "-",
                "Ticks/s": f"{np.mean([g['ticks_per_second'] for g in gated]):.1f}",
                "runs": str(len(gated)),
            }
        )
    return rows


def write_gate_table(results: list[dict], fallback: str, out: Path) -> Path | None:
    """gate_FALLBACK.md and .csv (the with/without table); None when no configuration has both kinds of run."""
    rows = gate_rows(results, fallback)
    if not rows:
        return None
    atomic_write_text(out / f"gate_{fallback}.md", markdown_table(rows, list(rows[0])) + "\n")
    atomic_write_text(out / f"gate_{fallback}.csv", csv_text(rows))
    return out / f"gate_{fallback}.md"


def gate_figure(results: list[dict], fallback: str, path: Path) -> None:
    """Bars of mean DS per configuration without and with the gate, one panel per agent; where a configuration
    ran on several seeds (n in its label), a whisker spans their lowest and highest DS."""
    pairs = gate_pairs(results, fallback)
    agents = sorted({k[0] for k, _, _ in pairs})
    if not agents:
        raise ValueError("no configuration has runs both with and without the gate")
    fig, axes = plt.subplots(
        len(agents), 1, figsize=(max(6.0, 0.55 * max(sum(k[0] == a for k, _, _ in pairs) for a in agents) + 2), 3.2 * len(agents)), squeeze=False
    )
    for ax, agent in zip(axes[:, 0], agents):
        mine = [(k, p, g) for k, p, g in pairs if k[0] == agent]
        x = np.arange(len(mine))
        for dx, runs, color, label in (
            (-0.2, [p for _, p, _ in mine], "tab:gray", "without the gate"),
            (0.2, [g for _, _, g in mine], "tab:green", f"gated ({fallback})"),
        ):
            scores = [[r["driving_score"] for r in rs] for rs in runs]
            ds = [float(np.mean(d)) for d in scores]
            span = [[m - min(d) for m, d in zip(ds, scores)], [max(d) - m for m, d in zip(ds, scores)]]  # lowest to highest seed
            bars = ax.bar(x + dx, ds, 0.4, color=color, label=label, yerr=span, error_kw={"lw": 0.8, "capsize": 2})
            ax.bar_label(bars, labels=[f"{v:.0f}" for v in ds], fontsize=6, padding=1)  # a 0 bar is seen as 0, not as missing
        names = [config_label(g[0]) + (f" (n={len(g)})" if len(g) > 1 else "") for _, _, g in mine]
        ax.set_xticks(x, names, rotation=45, ha="right", fontsize=8)
        ax.set_ylim(0, 112)
        ax.set_ylabel("DS")
        ax.set_title(f"{AGENT_NAMES.get(agent, agent)}: driving score with and without the {fallback} gate", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)


TABLES = {
    "table2_poltergeist": ("poltergeist", summary_rows),
    "table3_snal": ("snal", summary_rows),
    "table4_esia": ("esia", summary_rows),
    "table6_poltergeist_criteria": ("poltergeist", criteria_rows),
    "table7_snal_criteria": ("snal", criteria_rows),
    "table8_esia_criteria": ("esia", criteria_rows),
}


def write_tables(results: list[dict], out: Path) -> list[Path]:
    """Markdown and CSV of the six tables, and of table_NAME / table_NAME_criteria for each attack that is not
    one of the paper's three (a user's); returns the Markdown paths."""
    written = []
    paper = {attack for attack, _ in TABLES.values()}
    extra = sorted({r["attack"]["name"] for r in results} - paper - {"none"})
    tables = dict(TABLES)
    for attack in extra:
        name = re.sub(r"[^A-Za-z0-9]+", "_", attack).strip("_") or "attack"
        tables |= {f"table_{name}": (attack, summary_rows), f"table_{name}_criteria": (attack, criteria_rows)}
    for name, (attack, fn) in tables.items():
        rows = fn(results, attack)
        if not rows:
            continue
        cols = list(rows[0])
        atomic_write_text(out / f"{name}.md", markdown_table(rows, cols) + "\n")
        atomic_write_text(out / f"{name}.csv", csv_text(rows))
        written.append(out / f"{name}.md")
    return written


FIGURE4 = (
    ("none", None, None, None, "no attack"),
    ("poltergeist", None, None, 1, "Poltergeist d=1"),
    ("snal", 8, None, 1, "SNAL ε=8 d=1"),
    ("esia", None, "high", 1, "ESIA high d=1"),
)


def figure4(results_with_traces: list[tuple[dict, dict]], path: Path) -> None:
    """Grid of signed L_dev curves: agents x {none, Poltergeist d=1, SNAL eps=8 d=1, ESIA high d=1}."""
    agents = sorted({r["agent"] for r, _ in results_with_traces})
    if not agents:
        raise ValueError("no results for the figure")
    fig, axes = plt.subplots(len(agents), len(FIGURE4), figsize=(4 * len(FIGURE4), 2.6 * len(agents)), squeeze=False, sharey=True)
    for i, agent in enumerate(agents):
        for j, (name, eps, sev, d, title) in enumerate(FIGURE4):
            ax = axes[i, j]
            match = [(r, t) for r, t in results_with_traces if config_key(r) == (agent, name, eps, sev, d, ())]
            if match:
                r, t = min(match, key=lambda m: m[0]["seed"])
                if "attacked" in t and t["attacked"].any() and d and d > 1:
                    ax.fill_between(t["frame"], -1e3, 1e3, where=t["attacked"], color="tab:red", alpha=0.08, lw=0)
                ax.plot(t["frame"], t["lane_deviation"], lw=0.7, color="tab:blue" if name == "none" else "tab:red")
                label = f"seed {r['seed']}: DS {r['driving_score']:.1f}  R {r['route_completion']:.0f}"  # the lowest seed's run
                ax.text(0.02, 0.95, label, transform=ax.transAxes, va="top", fontsize=8)
            else:
                ax.text(0.5, 0.5, "not run", ha="center", va="center", transform=ax.transAxes)
            ax.axhline(0, color="k", lw=0.4)
            ax.set_title(f"{AGENT_NAMES.get(agent, agent)}: {title}", fontsize=8)
            ax.grid(alpha=0.3)
            if i == len(agents) - 1:
                ax.set_xlabel("frame")
            if j == 0:
                ax.set_ylabel("$L_{dev}$ (m)")
    lim = 1.0
    for _r, t in results_with_traces:
        if len(t["lane_deviation"]):
            lim = max(lim, float(np.percentile(np.abs(t["lane_deviation"]), 99.5)) * 1.1)
    axes[0, 0].set_ylim(-lim, lim)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
