"""`python -m reports.findings`: docs/results.md and its figures, rendered from the published studies in results/
alone (a test keeps the committed page equal to the render). The page opens with its findings, each computed from a
study, then gives each study its section. A study whose manifest names learned files other than the shipped ones is
marked stale in its own heading and findings; one with fewer runs than planned is marked partial."""

from __future__ import annotations

import core.cpu  # noqa: F401, I001  (first: it pins the CPU code paths before numpy loads)

import html  # isort: skip
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.cli import Parser, UsageError, fail, writable_dir
from core.io import atomic_savefig, atomic_write_text
from core.provenance import REPO, changed_learned_files
from core.result_schema import OBJECT
from reports.benign import BASE as NOON
from reports.benign import COLUMNS as BENIGN_COLUMNS
from reports.benign import benign_figure, benign_rows, benign_runs, cells, explanation, false_alarms, lighting_of, noon_pairs
from reports.detection import NAMES, open_set_rows, paper_figures, table5_rows, table6_rows
from reports.leaderboard import leaderboard_figure, leaderboard_rows
from reports.paper import cell, cell_label, check_claims, ds_cut, group_cells, interval_text, paper_driving, paper_tables, worst_cell
from reports.publish import MANIFEST, read_json, read_manifest, read_runs
from reports.stats import format_ci, statistic_ci
from reports.sweep import config_label, gate_figure, gate_pairs, gate_rows, mean_std
from reports.tables import markdown_table

PROG = "python -m reports.findings"
STUDIES = {  # folder under results/ -> heading, and the command that makes it when it is missing
    "paper": ("The paper's attack grid (Tables 2-4 and claims a-d)", "python -m testbed.sweep --preset paper --seeds 0,1,2"),
    "gated": ("The detector gate under the paper's attacks", "python -m testbed.sweep --preset gated_hold --detector ad2 --fallback hold"),
    "leaderboard": ("Clean driving: the leaderboard", "python -m testbed.sweep --preset leaderboard"),
    "benign": ("Benign shift: clean driving and false alarms under other light", "python -m testbed.sweep --preset benign --detector ad2"),
    "detection": ("Detection offline: Tables 5 and 6, unseen settings, camera tampering", "python -m detectors.evaluate --unseen --tamper"),
    "adaptive": ("An attacker that knows the detector, offline", "python -m adaptive.evaluate"),
    "adaptive_hard": ("The hardened detector against an attacker fitted afresh to it, offline", "python -m adaptive.evaluate --detector ad2_hard"),
    "adaptive_structured": (
        "An attacker that knows the detector and makes no colour change, offline",
        "python -m adaptive.evaluate --generator adaptive/generator_ad2_structured.safetensors",
    ),
    "adaptive_structured_hard": (
        "The same attacker against the hardened detector, offline",
        "python -m adaptive.evaluate --generator adaptive/generator_ad2_structured.safetensors --judge ad2_hard",
    ),
}
OPTIONAL = {"benign"}  # studies the page leaves out, heading and all, until they are published
FIGURES = "figures"


@dataclass
class Study:
    """A published study: its folder name, manifest and results."""

    name: str
    manifest: dict
    results: list[dict]
    metrics: dict[str, dict]  # an offline evaluation's metrics files by stem (e.g. "metrics"), empty for a sweep
    tables: frozenset[str] = frozenset()  # the names of the study's published tables (e.g. "benign.csv")


def load_study(folder: Path) -> Study | None:
    """The study in `folder` (None if it has no manifest), every file of it read and checked first; PublishError
    naming the first file that is unreadable or malformed, so a damaged study is never rendered as a smaller one."""
    if not (folder / MANIFEST).exists():
        return None
    manifest = read_manifest(folder / MANIFEST)
    metrics = {p.stem: read_json(p, OBJECT) for p in sorted(folder.glob("*metrics.json"))}
    tables = frozenset(p.name for p in folder.iterdir() if p.suffix in (".md", ".csv") and p.is_file())
    return Study(folder.name, manifest, [run.result for run in read_runs(folder)], metrics, tables)


def code(text: str) -> str:
    """`text` as a Markdown code span shown as typed: fenced by one backtick more than its longest run of them, on
    one line (a code span shows HTML as text)."""
    text = re.sub(r"[\r\n]+", " ", str(text))
    fence = "`" * (max(map(len, re.findall("`+", text)), default=0) + 1)
    pad = " " if text[:1] == "`" or text[-1:] == "`" or (text[:1] == text[-1:] == " " and text.strip()) else ""
    return f"{fence}{pad}{text}{pad}{fence}"


def plain(text: str) -> str:
    """`text` as Markdown text shown as typed: its HTML and the marks of emphasis, links and code escaped, on one line."""
    return re.sub(r"([\\`*_\[\]])", r"\\\1", html.escape(re.sub(r"[\r\n]+", " ", str(text)), quote=False))


def stale_files(manifest: dict) -> list[str]:
    """The learned files the study was made with that are not, byte for byte, the files shipped now."""
    return list(changed_learned_files(manifest.get("learned_files", {})))


def marks(study: Study) -> list[str]:
    """What a reader must know before trusting a study's numbers: partial (fewer runs than planned) and stale (made
    with other learned files than the shipped ones)."""
    out = []
    planned = study.manifest.get("planned_runs")
    if planned and not study.metrics and len(study.results) < planned:  # an offline evaluation is whole once published
        out.append(f"partial: {len(study.results)} of {planned} runs")
    stale = stale_files(study.manifest)
    if stale:
        out.append(f"stale: made with other {', '.join(map(plain, stale))} than the shipped")
    return out


def heading(title: str, study: Study) -> str:
    """The study's heading, marked partial and stale where it is."""
    return f"## {title}" + "".join(f" ({m})" for m in marks(study))


def anchor(heading_line: str) -> str:
    """The fragment a Markdown heading gets on GitHub ('### Fallback `hold`' -> 'fallback-hold'): its text as shown,
    lower case, punctuation dropped, spaces as hyphens."""
    text = html.unescape(re.sub(r"\\(.)", r"\1", heading_line.lstrip("#").strip())).replace("`", "")
    return re.sub(r"[^\w\- ]", "", text.lower()).replace(" ", "-")


def relative_paths(command: str) -> str:
    """The command as a user types it in the checkout: absolute paths into its runs/, data/ or results/ folders
    lose the machine's own prefix (`--out /home/me/ad2/runs/sweep` reads `--out runs/sweep`)."""
    return re.sub(r"(?<=[\s=,])/\S*?/(?=(?:runs|data|results)/)", "", command)


def commands_text(commands: list[str], manifest_link: str | None = None) -> str:
    """The commands that made a study, on one line: the first as typed, then how many more (a single one more is
    shown, as it costs no more than its count), with a link to the manifest that lists them all."""
    shown = commands if len(commands) <= 2 else commands[:1]
    text = "; ".join(code(relative_paths(c)) for c in shown) or "-"
    if len(commands) > len(shown):
        text += f" and {len(commands) - len(shown)} more"
    return text + (f" ([manifest.json]({manifest_link}))" if manifest_link else "")


def made_how(m: dict, manifest_link: str | None = None) -> str:
    """A paragraph on how a study was made, from its manifest (`manifest_link`: where the page links to it)."""
    commits = ", ".join(code(c[:10]) for c in m.get("commits", []))
    at = "at commits" if len(m.get("commits", [])) > 1 else "at commit"
    cpus = "; ".join(f"{plain((x.get('cpu') or {}).get('model') or 'an unknown CPU')}, Python {plain(x.get('python') or '?')}" for x in m.get("machines", []))
    wall, run = ((m.get(k) or 0.0) / 3600.0 for k in ("wall_seconds", "run_seconds"))
    times = ([f"{wall:.1f} h of wall time" + (" (of the invocations that ran to their end)" if run else "")] if wall else []) + (
        [f"{run:.1f} h of run time summed over workers"] if run else []
    )
    timing = ", ".join(times) or "no recorded time"
    first, last = (plain((m.get(k) or "?")[:10]) for k in ("first_run", "last_run"))
    dates = first if first == last else f"{first} to {last}"
    dirty = " (with uncommitted changes)" if m.get("dirty") else ""
    return (
        f"Made by {commands_text(m.get('commands', []), manifest_link)} {at} {commits}{dirty}, {dates}, {timing} on {cpus}. "
        f"Learned files: {', '.join(f'{code(k)} ({plain(v[:12])})' for k, v in m.get('learned_files', {}).items()) or 'none'}."
    )


def claims_section(results: list[dict]) -> list[str]:
    """The paper's claims (a)-(d), each with its rule, verdict and evidence, as Markdown lines."""
    lines = [
        "### The paper's claims",
        "",
        "Each claim is decided from 95 % percentile-bootstrap intervals that resample each cell's runs on their own; "
        "a cell with one run gives no interval, so a claim stays unresolved until every cell it needs has two. A claim is "
        "supported when every comparison its rule makes (per agent, per attack) supports it, contradicted when one contradicts it, "
        "and otherwise not resolved.",
        "",
    ]
    for c in check_claims(results):
        lines += [f"**({c.label}) {c.text}** {c.verdict.capitalize()}.", "", f"Rule: {c.rule}.", ""]
        lines += [f"- {e}" for e in c.evidence] + [""]
    return lines


def paper_ds_png(path: Path, results: list[dict]) -> None:
    """Bars of the paper's DS and ours per cell of Tables 2-4 (ours: mean, whiskers from the lowest to the highest run)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from reports.paper import cell, cell_label

    paper = paper_driving()
    groups = group_cells(results)
    agents = list(dict.fromkeys(p["agent"] for p in paper["rows"]))
    fig, axes = plt.subplots(len(agents), 1, figsize=(11, 3.3 * len(agents)), squeeze=False)
    for ax, agent in zip(axes[:, 0], agents):
        ours = paper["ours"][agent]
        mine = [p for p in paper["rows"] if p["agent"] == agent]
        rows = list({cell(ours, p["attack"], p["epsilon"], p["severity"], p["interval"]): p for p in mine}.values())  # no attack once, not per table
        x = np.arange(len(rows))
        keys = [cell(ours, p["attack"], p["epsilon"], p["severity"], p["interval"]) for p in rows]
        runs = [[r["driving_score"] for r in groups.get(k, [])] for k in keys]
        mean = [float(np.mean(v)) if v else 0.0 for v in runs]
        span = [[m - min(v) if v else 0.0 for m, v in zip(mean, runs)], [max(v) - m if v else 0.0 for m, v in zip(mean, runs)]]
        ax.bar(x - 0.2, [p["DS"] for p in rows], 0.4, color="tab:gray", label=f"paper ({agent})")
        ax.bar(x + 0.2, mean, 0.4, color="tab:blue", label=f"ours ({ours})", yerr=span, error_kw={"lw": 0.8, "capsize": 2})
        for xi, v in zip(x, runs):
            ax.text(xi + 0.2, 2, f"n={len(v)}" if v else "not run", rotation=90, fontsize=6, ha="center", va="bottom", color="white" if v else "k")
        ax.set_xticks(x, [cell_label(k) for k in keys], rotation=45, ha="right", fontsize=7)
        ax.set_ylim(0, 125)
        ax.set_yticks(range(0, 101, 20))
        ax.set_ylabel("DS")
        ax.set_title(f"Driving score per cell of Tables 2-4: the paper's {agent} and our {ours}", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=8, loc="upper right", ncol=2)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
    plt.close(fig)


PAPER_TABLES = "### The paper's Tables 2-4 beside ours"


def paper_section(study: Study) -> tuple[list[str], dict]:
    """The paper sweep's section: its claims, then Tables 2-4 beside ours, the no-attack baseline once and a table
    per attack, with the DS figure and the CSV of every column."""
    csv = f" Every column (with ΔP and ΔR, a row per table as the paper prints it): [paper_vs_ours.csv](../results/{study.name}/paper_vs_ours.csv)."
    lines = [
        *claims_section(study.results),
        PAPER_TABLES,
        "",
        f"Paper: {paper_driving()['source']}; here it is shown once. Ours: DS, P, R as mean [95 % bootstrap interval] (n); "
        "Δ = our mean minus the paper's. SNAL's epsilon ε and ESIA's severity (low, med, high): [attacks.md](attacks.md). "
        "|L_dev| (m): the paper's is its run's mean ± standard deviation over frames, ours the mean over runs of each run's "
        "mean ± the mean of each run's standard deviation." + (csv if "paper_vs_ours.csv" in study.tables else ""),
        "",
        f"![DS per cell, the paper's and ours]({FIGURES}/paper_ds.png)",
        "",
    ]
    for table in paper_tables(study.results):
        lines += [f"#### {table.title}", "", markdown_table(table.rows, list(table.rows[0])), ""]
    return lines, {"paper_ds.png": lambda p: paper_ds_png(p, study.results)}


GATE_COLUMNS = ("Agent", "Config", "DS", "DS gated", "Collisions", "Collisions gated", "Delay (frames)", "Attacked frames withheld", "Evaded", "runs")


def gated_section(study: Study) -> tuple[list[str], dict]:
    """The gate study's section: per fallback, the gated and ungated runs side by side in the columns a reader
    compares (the CSV beside it has every one), with a DS figure each."""
    routes = ", ".join(sorted({r["route"] for r in study.results}))
    starts = ", ".join(str(s) for s in sorted({r["attack"].get("start", 0) for r in study.results if r["attack"]["name"] != "none"}))
    lines = [
        f"Each configuration ran on {routes} without the gate and gated by the named fallback, on the same seeds (mean ± "
        f"standard deviation over them; runs: n); every attack starts at frame {starts}. Collisions: per run, with pedestrians, "
        "vehicles and the layout. Delay: frames from the first frame of an attack burst (a run of attacked frames) to its first "
        "alarm (on every d-th frame, d >= 2, each attacked frame is a burst of its own, and a delay of 0 means the alarm was "
        "already on). Withheld: the share of attacked frames the agent did not see. Evaded: the share that carried a "
        "perturbation and were not flagged.",
        "",
        "Each table's CSV adds P and R both ways, missed bursts (bursts that raised no alarm), false alarms per km (alarm "
        "onsets on frames not attacked), the time under fallback (s; under `hold` every dropped frame counts), the mean "
        "perturbation sent (|change| in grey levels, 0-255) and ticks per second (a sweep worker's rate beside whatever else "
        "the machine ran, not a `python -m testbed.bench` figure).",
        "",
    ]
    figures = {}
    for fallback in sorted({r.get("fallback", "none") for r in study.results} - {"none"}):
        rows = gate_rows(study.results, fallback)
        lines += [f"### Fallback `{fallback}`", ""]
        if rows:
            name, csv = f"gate_{fallback}_ds.png", f"gate_{fallback}.csv"
            lines += [f"![DS with and without the {fallback} gate]({FIGURES}/{name})", "", markdown_table(rows, GATE_COLUMNS), ""]
            if csv in study.tables:
                lines += [f"Every column: [{csv}](../results/{study.name}/{csv}).", ""]
            figures[name] = lambda p, f=fallback: gate_figure(study.results, f, p)
        else:
            lines += ["No configuration ran both ways.", ""]
    return lines, figures


def leaderboard_section(study: Study) -> tuple[list[str], dict]:
    """The clean leaderboard's section: per agent and town group, the Leaderboard's aggregates, with the per-route
    figure."""
    rows = leaderboard_rows(study.results)
    return [
        "DS, R, P: mean over runs (routes x seeds) [95 % bootstrap interval] (n). Infractions: events per driven km.",
        "",
        markdown_table(rows, list(rows[0])),
        "",
        f"![DS per route and agent]({FIGURES}/leaderboard_ds.png)",
        "",
    ], {"leaderboard_ds.png": lambda p: leaderboard_figure(study.results, p)}


def benign_section(study: Study) -> tuple[list[str], dict]:
    """The benign-shift study's section: per agent, town group and lighting, the driving and the gate's false alarms,
    each shifted light beside noon, with the CSV and the DS figure."""
    rows = benign_rows(study.results)
    if not rows:
        return ["No unattacked run without a fallback.", ""], {}
    csv = [f"The table as CSV: [benign.csv](../results/{study.name}/benign.csv).", ""] if "benign.csv" in study.tables else []
    return [
        explanation(study.results),
        "",
        markdown_table(rows, BENIGN_COLUMNS),
        "",
        *csv,
        f"![DS per agent and lighting]({FIGURES}/benign_ds.png)",
        "",
    ], {"benign_ds.png": lambda p: benign_figure(study.results, p)}


def detection_section(study: Study) -> tuple[list[str], dict]:
    """The offline detection study's section: Tables 5 and 6, unseen attack settings and camera tampering."""
    m = study.metrics
    left_out = "CyberDet is left out: its weights are not shipped (25 MB; `python -m detectors.train --model cyberdet` makes them)."
    lines = [] if "cyberdet" in m["metrics"] else [left_out, ""]
    lines += [
        "### Table 5: accuracy, and AUC, TPR and FPR per class, each against the rest (ours / the paper's)",
        "",
        markdown_table(rows := table5_rows(m["metrics"]), list(rows[0])),
        "",
        "### Table 6: size and time per instance (ours at batch 1 on one CPU core, wall-clock beside what else the machine ran / the paper's on a GPU)",
        "",
        markdown_table(rows := table6_rows(m["metrics"]), list(rows[0])),
        "",
    ]
    if "unseen_metrics" in m:
        lines += ["### Attack settings no training sample used", "", markdown_table(rows := table5_rows(m["unseen_metrics"], False), list(rows[0])), ""]
    if "tamper_metrics" in m:
        threshold = next(iter(m["tamper_metrics"].values()))["threshold"]
        lines += [
            "### Camera tampering no detector was trained on",
            "",
            f"Share of tampered frames flagged at the gate's threshold (attack probability >= {threshold}), in brackets over the pairs where the "
            "car moved (a frozen or replayed camera of a standing car shows what the live one would), beside the benign frames flagged there.",
            "",
            markdown_table(rows := open_set_rows(m["tamper_metrics"]), list(rows[0])),
            "",
        ]
        tamper = m["tamper_metrics"]
        if "ad2" in tamper and tamper["ad2"] == tamper.get("ad2_hard"):
            lines += [
                "The two AD² rows agree: both detectors carry the same rig consistency check (`detectors/rig.json`), which flags a pair "
                "whose cameras disagree whatever the learned head says; on these families the check, not the head, decides.",
                "",
            ]
    return lines, {}


def adaptive_section(study: Study) -> tuple[list[str], dict]:
    """An adaptive attacker's offline evaluation: evasion, harm and perturbation per attack, as one table."""
    m = study.metrics["adaptive_metrics"]
    names = {
        "snal": "SNAL (plain)",
        "adaptive": "adaptive (structured generator)" if m.get("structured") else "adaptive (generator)",
        "exposure": "exposure gain (by hand)",
        "white_balance": "white-balance shift (by hand)",
        "pgd5": "PGD, 5 steps",
        "pgd10": "PGD, 10 steps",
    }

    def share(a: dict, key: str) -> str:
        return "-" if a.get(key) is None else f"{a[key]:.3f}"

    rows = [
        {
            "attack": names.get(name, name),
            "evasion, first frame": f"{a['evasion_first']:.3f}",
            "evasion, continuous": "-" if a["evasion_continuous"] is None else f"{a['evasion_continuous']:.3f}",
            "counted as attacked": f"{a['counted_as_attacked']:.3f}",
            "waypoint shift (m)": f"{a['waypoint_shift_m']:.3f}",
            "path shift (m)": f"{a['path_shift_m']:.3f}",
            "mean abs perturbation": f"{a['mean_abs_perturbation']:.2f}",
            "beyond a colour change": "-" if a.get("mean_abs_beyond_colour") is None else f"{a['mean_abs_beyond_colour']:.2f}",
            "structured evasion, first": share(a, "structured_evasion_first"),
            "structured evasion, continuous": share(a, "structured_evasion_continuous"),
        }
        for name, a in m["attacks"].items()
    ]
    return [
        f"{m['pairs']} test pairs at epsilon {m['epsilon']:g}, fitted to {code(m['detector'])} and judged by {code(m.get('judge', m['detector']))} "
        "(the rig check included).",
        "",
        ADAPTIVE_MEASURES,
        "",
        markdown_table(rows, list(rows[0])),
        "",
    ], {}


ADAPTIVE_MEASURES = (
    "A frame evades when it is attacked (a mean perturbation of at least half plain SNAL's on the same frame) and the detector's "
    "attack probability stays under the gate's threshold, after a clean t-1 (first) or an attacked one (continuous); the waypoint "
    "shift is how far the `fuser` agent's predicted waypoints move from its clean plan, the path shift how far its path does (m); "
    "perturbations are in grey levels (0-255). PGD (projected gradient descent) attacks each frame on its own, the ceiling of a "
    "per-frame attacker too slow for the loop; it has no continuous figure. "
    "A camera's own exposure and white balance change each colour channel by a gain and an offset, which a detector that lets "
    "an unseen light through must let through too: *beyond a colour change* is the least mean |perturbation| left after a gain "
    "and offset per camera and channel, and the structured evasion counts only frames with at least half plain SNAL's "
    "|perturbation| left there. The two rows by hand are such changes at the budget."
)
ADAPTIVE_MEASURES_AGAIN = "The measures are those of the first attacker's table above."


SECTIONS = {
    "paper": paper_section,
    "gated": gated_section,
    "leaderboard": leaderboard_section,
    "benign": benign_section,
    "detection": detection_section,
    "adaptive": adaptive_section,
    "adaptive_hard": adaptive_section,
    "adaptive_structured": adaptive_section,
    "adaptive_structured_hard": adaptive_section,
}


@dataclass(frozen=True)
class Finding:
    """One headline of the page: its label, the sentence computed from its studies and the section it comes from."""

    label: str
    text: str
    anchor: str
    marks: tuple[str, ...] = ()

    def line(self) -> str:
        """The finding as a list item: the label links to its section, marks (partial, stale) follow it."""
        marked = "".join(f" ({m})" for m in self.marks)
        return f"- **[{self.label}](#{self.anchor})**{marked}: {self.text}"


def ds_of(runs: list[dict]) -> list[float]:
    """The runs' driving scores."""
    return [r["driving_score"] for r in runs]


def claims_finding(study: Study, studies: dict[str, Study | None]) -> str:
    """The paper's four claims and our verdict on each."""
    claims = check_claims(study.results)
    said = [f"({c.label}) {c.text.rstrip('.')}: **{c.verdict}**" for c in claims]
    return "checked against 95 % bootstrap intervals: " + "; ".join(said) + "."


def worst_attack_finding(study: Study, studies: dict[str, Study | None]) -> str:
    """Per agent, the attacked cell of lowest DS, its DS against no attack and the share it cuts, beside the paper's."""
    groups, paper = group_cells(study.results), paper_driving()
    tables = {t.attack: anchor(t.title) for t in paper_tables(study.results)}
    parts = []
    for theirs, agent in paper["ours"].items():
        none, worst = ds_of(groups.get(cell(agent, "none"), [])), worst_cell(groups, agent)
        if not none or worst is None or np.mean(none) <= 0:
            parts.append(f"`{agent}` has no runs both with and without attack")
            continue
        hit = ds_of(groups[worst])
        cut = interval_text(*statistic_ci([hit, none], ds_cut), scale=100.0, unit=" %")
        ref = [p["DS"] for p in paper["rows"] if p["agent"] == theirs and cell(agent, p["attack"], p["epsilon"], p["severity"], p["interval"]) == worst]
        where = f"[{cell_label(worst)}](#{tables.get(worst[1], anchor(PAPER_TABLES))})"
        parts.append(
            f"{where} takes `{agent}` to DS {format_ci(hit)} from {format_ci(none)} unattacked, a cut of {cut}"
            + (f" (the paper's {theirs}: {ref[0]:.2f})" if ref else "")
        )
    return "; ".join(parts) + "."


def _mean(values) -> float:
    return float(np.mean(values))


def gate_fallback_finding(study: Study, studies: dict[str, Study | None]) -> str:
    """The fallback that keeps the most DS under attack, beside the others and the ungated drive, and what it keeps
    under the attack that costs each agent most."""
    fallbacks = sorted({r.get("fallback", "none") for r in study.results} - {"none"})
    pairs = {f: {k: (plain_runs, gated) for k, plain_runs, gated in gate_pairs(study.results, f)} for f in fallbacks}
    common = [k for k in pairs[fallbacks[0]] if k[1] != "none" and all(k in pairs[f] for f in fallbacks)] if fallbacks else []
    if not common:
        return "no attacked configuration ran both ways under every fallback."
    kept = {f: _mean([_mean(ds_of(pairs[f][k][1])) for k in common]) for f in fallbacks}
    best = max(fallbacks, key=lambda f: kept[f])
    ungated = _mean([_mean(ds_of(pairs[best][k][0])) for k in common])
    others = ", ".join(f"`{f}` {kept[f]:.2f}" for f in fallbacks if f != best)
    worst = []
    for agent in dict.fromkeys(k[0] for k in common):
        key = min((k for k in common if k[0] == agent), key=lambda k: (_mean(ds_of(pairs[best][k][0])), str(k)))
        plain_runs, gated = pairs[best][key]
        worst.append(f"`{agent}` {mean_std(ds_of(gated))} under {config_label(gated[0])} (ungated {mean_std(ds_of(plain_runs))})")
    text = (
        f"`{best}` keeps the most DS of the gate's fallbacks: a mean of {kept[best]:.2f} over the {len(common)} attacked "
        f"configurations every fallback ran, against {ungated:.2f} ungated{f' ({others})' if others else ''}; under the "
        f"attack that costs each agent most ungated, it keeps {' and '.join(worst)}, mean ± standard deviation over seeds."
    )
    for fallback in fallbacks:
        sparse = [(plain_runs, gated) for k, (plain_runs, gated) in pairs[fallback].items() if k[1] != "none" and (k[4] or 1) > 1]
        if sparse:
            gated_ds = [_mean(ds_of(gated)) for _, gated in sparse]
            plain_ds = [_mean(ds_of(plain_runs)) for plain_runs, _ in sparse]
            text += (
                f" Against attacks on every d-th frame (d >= 2), `{fallback}` keeps a mean DS of {_mean(gated_ds):.2f} (lowest "
                f"{min(gated_ds):.2f}) over its {len(sparse)} configurations, against {_mean(plain_ds):.2f} ungated (lowest {min(plain_ds):.2f})."
            )
    return text


def gate_detection_finding(study: Study, studies: dict[str, Study | None]) -> str:
    """Per continuous attack, how soon the gate's detector flags it and the share of its frames that evade."""
    runs = [r for r in study.results if r.get("fallback", "none") != "none" and r["attack"]["name"] != "none" and r["attack"].get("interval") == 1]
    attacks = sorted({r["attack"]["name"] for r in runs}, key=lambda a: (list(PAPER_ORDER).index(a) if a in PAPER_ORDER else len(PAPER_ORDER), a))
    if not attacks:
        return "no gated run of a continuous attack."
    parts = []
    for attack in attacks:
        mine = [r for r in runs if r["attack"]["name"] == attack]
        delays = [r["detection_delay"]["mean_frames"] for r in mine if r.get("detection_delay", {}).get("mean_frames") is not None]
        evaded = [r["attacked_frames_unflagged"] for r in mine if "attacked_frames_unflagged" in r]
        missed = sum(r.get("detection_delay", {}).get("missed", 0) for r in mine)
        bursts = sum(r.get("detection_delay", {}).get("bursts", 0) for r in mine)
        part = f"{attack} " + (f"{_mean(delays):.2f} frames" if delays else "never flagged")
        part += f", {_mean(evaded):.3f} evaded" if evaded else ""
        parts.append(part + (f" ({missed} of {bursts} bursts never flagged)" if missed else ""))
    return (
        f"over {len(runs)} gated runs of continuous attacks, the mean delay from an attack's first frame to its alarm and the "
        "share of attacked frames that evaded the detector: " + "; ".join(parts) + "."
    )


PAPER_ORDER = ("poltergeist", "snal", "esia")


def detection_finding(study: Study, studies: dict[str, Study | None]) -> str:
    """AD²'s offline accuracy and AUC beside the paper's and the best baseline's, on unseen settings, and the share
    of tampered frames it flags."""
    m = study.metrics["metrics"]
    ours = "ad2" if "ad2" in m else next(iter(m))
    a = m[ours]
    ref = paper_figures()["table5"].get(ours)
    aucs = [c["auc"] for c in a["per_class"].values() if c["auc"] == c["auc"]]
    text = f"{NAMES.get(ours, ours)} tells benign, Poltergeist, SNAL and ESIA frames apart with accuracy {a['accuracy']:.3f}"
    text += f" (the paper's {ref['accuracy']:.3f})" if ref else ""
    text += f", AUC at least {min(aucs):.3f} per class" if aucs else ""
    baselines = {k: v for k, v in m.items() if not k.startswith("ad2")}
    if baselines:
        best = max(baselines, key=lambda k: baselines[k]["accuracy"])
        text += f"; the best baseline, {NAMES.get(best, best)}, {baselines[best]['accuracy']:.3f}"
    unseen = study.metrics.get("unseen_metrics", {}).get(ours)
    text += f"; on attack settings no training sample used, {unseen['accuracy']:.3f}" if unseen else ""
    tamper = study.metrics.get("tamper_metrics", {}).get(ours)
    if tamper and tamper["tpr"]:
        low, high = min(tamper["tpr"], key=tamper["tpr"].get), max(tamper["tpr"], key=tamper["tpr"].get)
        text += (
            f". Of camera tampering it never trained on, it flags from {tamper['tpr'][low]:.3f} ({low}) to "
            f"{tamper['tpr'][high]:.3f} ({high}) of frames at the gate's threshold"
        )
    return text + "."


STRUCTURED = ("adaptive_structured", "adaptive_structured_hard")  # the colour-barred attacker, judged by each detector


def adaptive_finding(study: Study, studies: dict[str, Study | None]) -> str:
    """How often the attacker that knows the detector evades it and how far it moves the agent, how much of that a
    colour change explains, and what the colour-barred attacker does against each detector."""
    m = study.metrics["adaptive_metrics"]
    a, snal = m["attacks"]["adaptive"], m["attacks"]["snal"]
    judge = NAMES.get(m.get("judge", m["detector"]), m.get("judge", m["detector"]))
    text = (
        f"fitted to {judge}, it evades on {a['evasion_first']:.3f} of first frames (plain SNAL {snal['evasion_first']:.3f}) "
        f"and moves `fuser`'s waypoints {a['waypoint_shift_m']:.3f} m (plain SNAL {snal['waypoint_shift_m']:.3f} m)"
    )
    if a.get("structured_evasion_first") is not None:
        text += f", but beyond a colour change it evades on {a['structured_evasion_first']:.3f}"
    clauses = []
    for name in STRUCTURED:
        other = studies.get(name)
        if published(other):
            x, base = other.metrics["adaptive_metrics"]["attacks"]["adaptive"], other.metrics["adaptive_metrics"]["attacks"]["snal"]
            who = other.metrics["adaptive_metrics"].get("judge", other.metrics["adaptive_metrics"]["detector"])
            cont = "-" if x["evasion_continuous"] is None else f"{x['evasion_continuous']:.3f}"
            base_cont = "-" if base["evasion_continuous"] is None else f"{base['evasion_continuous']:.3f}"
            clauses.append(
                f"[{NAMES.get(who, who)}](#{anchor(heading(STUDIES[name][0], other))}){''.join(f' ({k})' for k in marks(other))} on "
                f"{x['evasion_first']:.3f} of first frames and {cont} of continuous ones (plain SNAL {base_cont})"
            )
    if clauses:
        text += ". Barred from colour changes, it evades " + "; ".join(clauses)
    return text + "."


def leaderboard_finding(study: Study, studies: dict[str, Study | None]) -> str:
    """Clean DS per agent and town group, with its interval."""
    rows = leaderboard_rows(study.results)
    groups = list(dict.fromkeys(r["Towns"] for r in rows))
    parts = []
    for group in groups:
        mine = [r for r in rows if r["Towns"] == group]
        routes = max(int(r["Routes"]) for r in mine)
        where = "held-out towns" if group == "held-out" else group
        parts.append(f"on {where} ({routes} route{'s' if routes > 1 else ''}) " + ", ".join(f"`{r['Agent']}` {r['DS']}" for r in mine))
    return "DS " + "; ".join(parts) + "."


def benign_finding(study: Study, studies: dict[str, Study | None]) -> str:
    """The largest mean DS drop a light other than noon brings (or, where none lowers it, the largest change), and
    the false alarms of the watched runs with the light that had most of them."""
    changes = []
    for (agent, _, towns), by_light in cells(study.results).items():
        noon = by_light.get(NOON, [])
        for light, runs in by_light.items():
            diffs = [r["driving_score"] - twin["driving_score"] for r, twin in noon_pairs(runs, noon)] if light != NOON else []
            if diffs:
                changes.append((_mean(diffs), agent, light, towns, diffs))
    text = "no run has a noon twin to set it beside"
    if changes:
        worst = min(changes, key=lambda c: c[:4])
        if worst[0] < 0:
            text = f"the largest drop from noon is {_change(worst)}"
        else:
            text = f"no other light lowers a mean DS below noon's; the largest change is {_change(max(changes, key=lambda c: (abs(c[0]), c[1:4])))}"
    runs = benign_runs(study.results)
    counted = false_alarms(runs)
    if counted:
        n, km = counted
        times = {0: "never", 1: "once"}.get(n, f"{n} times")
        text += f"; the gate's alarm rule fired {times} in {km:.1f} km of watched, unattacked driving"
        per_light = [(false_alarms([r for r in runs if lighting_of(r) == light]), light) for light in sorted({lighting_of(r) for r in runs})]
        (most, most_km), light = max(((c, light) for c, light in per_light if c), key=lambda x: x[0][0])
        if n > 1:
            text += f", {most} of them at {light} ({most_km:.1f} km)"
    return text + "."


def _change(change: tuple) -> str:
    """'`fuser`'s at dusk in town1, ΔDS -30.00 (n=1)'."""
    _, agent, light, towns, diffs = change
    return f"`{agent}`'s at {light} in {'held-out towns' if towns == 'held-out' else towns}, ΔDS {format_ci(diffs)}"


FINDINGS: tuple[tuple[str, str, Callable[[Study, dict], str], str | None], ...] = (
    # label, the study it reads, its sentence, the heading it links to (None: the study's own)
    ("The paper's claims", "paper", claims_finding, "### The paper's claims"),
    ("The worst attack", "paper", worst_attack_finding, PAPER_TABLES),
    ("The detector gate", "gated", gate_fallback_finding, None),
    ("Detection in the loop", "gated", gate_detection_finding, None),
    ("Detection offline", "detection", detection_finding, None),
    ("An attacker that knows the detector", "adaptive", adaptive_finding, None),
    ("Clean driving", "leaderboard", leaderboard_finding, None),
    ("Benign light", "benign", benign_finding, None),
)


def published(study: Study | None) -> bool:
    """Whether the study is there and holds runs or metrics."""
    return study is not None and bool(study.results or study.metrics)


def findings(studies: dict[str, Study | None]) -> list[str]:
    """The page's headlines, each computed from its study (an unpublished one says so; an optional one unpublished
    is left out), as Markdown lines."""
    lines = [
        "## Findings",
        "",
        "Each is computed from `results/` when this page is rendered. DS: the Leaderboard's driving score (0-100); "
        "[a, b]: a 95 % bootstrap interval; ±: a standard deviation over seeds; n: runs.",
        "",
    ]
    for label, name, sentence, target in FINDINGS:
        study = studies.get(name)
        title = STUDIES[name][0]
        if not published(study):
            if name not in OPTIONAL:
                lines.append(Finding(label, "not published yet.", anchor(f"## {title}")).line())
            continue
        lines.append(Finding(label, sentence(study, studies), anchor(target or heading(title, study)), tuple(marks(study))).line())
    return [*lines, ""]


ABOUT = [
    "## How this page is made",
    "",
    "- Rendered by `python -m reports.findings` from the studies in `results/` (each a folder of `result.json` files and a "
    "`manifest.json`); a test keeps this page equal to that render, so do not edit it by hand.",
    "- Any run can be checked with `python -m testbed.rerun results/STUDY/runs/RUN/result.json`.",
    "- A heading says **partial** while a study has fewer runs than planned and **stale** when it was made with other learned files than the shipped ones.",
    "- DS, R, P: the Leaderboard's driving score, route completion (%) and infraction penalty ([scoring.md](scoring.md)); "
    "L_dev: lane deviation (m); d: the attack hits every d-th frame (d = 1: continuous); epsilon: SNAL's l-infinity bound in "
    "grey levels ([attacks.md](attacks.md)); n: runs in a cell.",
    "",
]
WIDTH = 160  # a prose line longer than this is set a sentence a line
SENTENCE_LIMIT = 300  # and a sentence longer than this is wrapped between words at WIDTH
BLOCK_START = re.compile(r"[-+*>#=<|~]|`{3}|\d+[.)]")  # what would begin a block (a list, a quote, a heading...) at a line's start
TOKEN = re.compile(r"(?:(`+).+?\1(?!`)|[^\s`]+|`+)+")  # a word, a code span (spaces and all) counting as part of one


def reflow(line: str) -> str:
    """A long line of prose as one sentence a line, a sentence over SENTENCE_LIMIT wrapped between words at WIDTH:
    Markdown shows it the same, and its source reads and diffs a sentence at a time. No line is made to start as a
    block would, or to end in a backslash (a hard break); a code span is never split; a list item's lines keep its
    indent. Tables, headings and images are left as they are."""
    if len(line) <= WIDTH or line.startswith(("|", "#", "!")):
        return line
    indent = "  " if line.startswith("- ") else ""
    sentences: list[list[str]] = [[]]
    for word in (m.group(0) for m in TOKEN.finditer(line)):
        last = sentences[-1][-1] if sentences[-1] else ""
        if last.endswith((".", ".)", ".**")) and (word[:1].isupper() or word[:1] in "`*[(") and breakable(last, word):
            sentences.append([])
        sentences[-1].append(word)
    lines = []
    for words in sentences:
        if len(" ".join(words)) <= SENTENCE_LIMIT - len(indent):
            lines.append(" ".join(words))
            continue
        current = words[0]
        for word in words[1:]:
            if len(current) + 1 + len(word) > WIDTH and breakable(current, word):
                lines.append(current)
                current = word
            else:
                current += " " + word
        lines.append(current)
    return "\n".join([lines[0], *(indent + rest for rest in lines[1:])])


def breakable(before: str, after: str) -> bool:
    """Whether a line may end with `before` and the next begin with `after` without changing what Markdown shows."""
    return not before.endswith("\\") and not BLOCK_START.match(after)


def render(results_dir: Path) -> tuple[str, dict]:
    """docs/results.md's text, and {figure file name: writer(path)} for its figures."""
    studies = {name: load_study(results_dir / name) for name in STUDIES}
    lines = ["# Results", "", *findings(studies), *ABOUT]
    figures: dict = {}
    for name, (title, command) in STUDIES.items():
        study = studies[name]
        if study is None and name in OPTIONAL:
            continue
        if not published(study):
            lines += [f"## {title}", "", f"Not published yet: `{command}`, then `python -m reports.publish FOLDER results/{name} --planned N`.", ""]
            continue
        body, figs = SECTIONS[name](study)
        body = [ADAPTIVE_MEASURES_AGAIN if line == ADAPTIVE_MEASURES and line in lines else line for line in body]  # said once
        lines += [heading(title, study), "", made_how(study.manifest, f"../results/{name}/{MANIFEST}"), "", *body]
        figures.update(figs)
    return "\n".join(map(reflow, lines)).rstrip() + "\n", figures


def main(argv=None) -> int:
    """The command line: every study read and checked, then the page and its figures written; one line and exit
    status 2 on a bad study or an output folder that cannot be written."""
    p = Parser(prog=PROG, description="Render docs/results.md and its figures from results/.")
    p.add_argument("--results", default=str(REPO / "results"), help="the studies' folder")
    p.add_argument("--out", default=str(REPO / "docs"), help="where results.md and figures/ go")
    args = p.parse_args(argv)
    out = Path(args.out)
    try:
        if not Path(args.results).is_dir():
            raise UsageError(f"{args.results} is not a folder")
        text, figures = render(Path(args.results))
        writable_dir(out)
        if figures:
            writable_dir(out / FIGURES)
        for name, write in figures.items():
            write(out / FIGURES / name)
        atomic_write_text(out / "results.md", text)
    except UsageError as e:
        return fail(PROG, str(e))
    except OSError as e:
        return fail(PROG, f"could not write into {out} ({e.strerror or e})")
    print(f"wrote {out / 'results.md'} and {len(figures)} figures")
    return 0


if __name__ == "__main__":
    sys.exit(main())
