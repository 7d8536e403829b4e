"""`python -m reports.findings`: docs/results.md and its figures, rendered from the published studies in results/
alone (a test keeps the committed page equal to the render). A study whose manifest names learned files other than
the shipped ones is marked stale in its own heading; one with fewer runs than planned is marked partial."""

from __future__ import annotations

import testbed.cpu  # noqa: F401, I001  (first: it pins the CPU code paths before numpy loads)

import html  # isort: skip
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reports.benign import COLUMNS as BENIGN_COLUMNS
from reports.benign import benign_figure, benign_rows, explanation
from reports.detection import open_set_rows, table5_rows, table6_rows
from reports.io import atomic_savefig, atomic_write_text
from reports.leaderboard import leaderboard_figure, leaderboard_rows
from reports.paper import check_claims, group_cells, paper_driving, paper_vs_ours_rows
from reports.publish import MANIFEST, read_json, read_manifest, read_runs
from reports.sweep import gate_figure, gate_rows
from reports.tables import markdown_table
from testbed.cli import Parser, UsageError, fail, writable_dir
from testbed.record import REPO, changed_learned_files
from testbed.result_schema import OBJECT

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


def heading(title: str, study: Study) -> str:
    """The study's heading, marked partial and stale where it is."""
    marks = []
    planned = study.manifest.get("planned_runs")
    if planned and not study.metrics and len(study.results) < planned:  # an offline evaluation is whole once published
        marks.append(f"partial: {len(study.results)} of {planned} runs")
    stale = stale_files(study.manifest)
    if stale:
        marks.append(f"stale: made with other {', '.join(map(plain, stale))} than the shipped")
    return f"## {title}" + "".join(f" ({m})" for m in marks)


def relative_paths(command: str) -> str:
    """The command as a user types it in the checkout: absolute paths into its runs/, data/ or results/ folders
    lose the machine's own prefix (`--out /home/me/ad2/runs/sweep` reads `--out runs/sweep`)."""
    return re.sub(r"(?<=[\s=,])/\S*?/(?=(?:runs|data|results)/)", "", command)


def made_how(m: dict) -> str:
    """A paragraph on how a study was made, from its manifest."""
    commits = ", ".join(code(c[:10]) for c in m.get("commits", []))
    at = "at commits" if len(m.get("commits", [])) > 1 else "at commit"
    cpus = "; ".join(f"{plain((x.get('cpu') or {}).get('model') or 'an unknown CPU')}, Python {plain(x.get('python') or '?')}" for x in m.get("machines", []))
    wall, run = ((m.get(k) or 0.0) / 3600.0 for k in ("wall_seconds", "run_seconds"))
    times = ([f"{wall:.1f} h of wall time" + (" (of the invocations that ran to their end)" if run else "")] if wall else []) + (
        [f"{run:.1f} h of run time summed over workers"] if run else []
    )
    timing = ", ".join(times) or "no recorded time"
    cmds = "; ".join(code(relative_paths(c)) for c in m.get("commands", [])) or "-"
    first, last = (plain((m.get(k) or "?")[:10]) for k in ("first_run", "last_run"))
    dates = first if first == last else f"{first} to {last}"
    dirty = " (with uncommitted changes)" if m.get("dirty") else ""
    return (
        f"Made by {cmds} {at} {commits}{dirty}, {dates}, {timing} on {cpus}. "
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


def paper_section(study: Study) -> tuple[list[str], dict]:
    """The paper sweep's section: its claims and Tables 2-4 beside ours, with the DS figure."""
    lines = [
        *claims_section(study.results),
        "### The paper's Tables 2-4 beside ours",
        "",
        f"Paper: {paper_driving()['source']}. Ours: DS, P, R as mean [95 % bootstrap interval] (n); Δ = our mean minus the paper's. "
        "Parameter: SNAL's epsilon, ESIA's severity (low, med, high; [attacks.md](attacks.md)). |L_dev| (m): the paper's is its run's "
        "mean ± standard deviation over frames, ours the mean over runs of each run's mean ± the mean of each run's standard deviation.",
        "",
        f"![DS per cell, the paper's and ours]({FIGURES}/paper_ds.png)",
        "",
    ]
    rows = paper_vs_ours_rows(study.results)
    lines += [markdown_table(rows, list(rows[0])), ""]
    return lines, {"paper_ds.png": lambda p: paper_ds_png(p, study.results)}


def gated_section(study: Study) -> tuple[list[str], dict]:
    """The gate study's section: per fallback, the gated and ungated runs side by side, with a DS figure each."""
    routes = ", ".join(sorted({r["route"] for r in study.results}))
    starts = ", ".join(str(s) for s in sorted({r["attack"].get("start", 0) for r in study.results if r["attack"]["name"] != "none"}))
    lines = [
        f"Each configuration ran on {routes} without the gate and gated by the named fallback, on the same seeds (mean ± "
        f"standard deviation over them; runs: n); every attack starts at frame {starts}. Collisions: per run, with pedestrians, "
        "vehicles and the layout; false alarms / km: alarm onsets on frames not attacked, per driven km. Delay: frames from the "
        "first frame of an attack burst (a run of attacked frames) to its first alarm; missed bursts: bursts that raised none "
        "(on every d-th frame, d >= 2, each attacked frame is a burst of its own, and a delay of 0 means the alarm was already "
        "on); fallback (s): time the agent did not drive on the live cameras (under `hold`, every dropped frame counts); "
        "withheld: the share of attacked frames the agent did not see; evaded: the share that carried a perturbation and were "
        "not flagged; mean perturbation: mean |change| in grey levels (0-255); ticks/s: a sweep worker's rate beside whatever "
        "else the machine ran, not a `python -m testbed.bench` figure.",
        "",
    ]
    figures = {}
    for fallback in sorted({r.get("fallback", "none") for r in study.results} - {"none"}):
        rows = gate_rows(study.results, fallback)
        lines += [f"### Fallback `{fallback}`", ""]
        if rows:
            name = f"gate_{fallback}_ds.png"
            lines += [f"![DS with and without the {fallback} gate]({FIGURES}/{name})", "", markdown_table(rows, list(rows[0])), ""]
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


def render(results_dir: Path) -> tuple[str, dict]:
    """docs/results.md's text, and {figure file name: writer(path)} for its figures."""
    lines = [
        "# Results",
        "",
        "Rendered by `python -m reports.findings` from the studies in `results/` (each a folder of `result.json` files and a "
        "`manifest.json`); a test keeps this page equal to that render, so do not edit it by hand. Any run can be checked with "
        "`python -m testbed.rerun results/STUDY/runs/RUN/result.json`. A heading says **partial** while a study has fewer runs "
        "than planned and **stale** when it was made with other learned files than the shipped ones. DS, R, P: the Leaderboard's "
        "driving score, route completion (%) and infraction penalty ([scoring.md](scoring.md)); L_dev: lane deviation (m); d: the "
        "attack hits every d-th frame (d = 1: continuous); epsilon: SNAL's l-infinity bound in grey levels ([attacks.md](attacks.md)); "
        "n: runs in a cell.",
        "",
    ]
    figures: dict = {}
    for name, (title, command) in STUDIES.items():
        study = load_study(results_dir / name)
        if study is None and name in OPTIONAL:
            continue
        if study is None or not (study.results or study.metrics):
            lines += [f"## {title}", "", f"Not published yet: `{command}`, then `python -m reports.publish FOLDER results/{name} --planned N`.", ""]
            continue
        body, figs = SECTIONS[name](study)
        body = [ADAPTIVE_MEASURES_AGAIN if line == ADAPTIVE_MEASURES and line in lines else line for line in body]  # said once
        lines += [heading(title, study), "", made_how(study.manifest), "", *body]
        figures.update(figs)
    return "\n".join(lines).rstrip() + "\n", figures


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
