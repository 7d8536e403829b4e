"""The paper beside us: its Tables 2-4 next to a sweep's cells (paper_vs_ours), and its headline claims checked
against the sweep's numbers with bootstrap intervals over seeds (claims)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.io import atomic_write_text
from reports.stats import format_ci, statistic_ci
from reports.tables import csv_text, markdown_table

PAPER_DRIVING = Path(__file__).with_name("paper_driving.json")


def paper_driving() -> dict:
    """The transcribed Tables 2-4: {"source", "ours": {paper agent: our agent}, "rows": [...]}."""
    return json.loads(PAPER_DRIVING.read_text())


def cell(agent: str, attack: str, epsilon=None, severity=None, interval=None) -> tuple:
    """A grid cell's key; the no-attack cell has no parameters and no interval."""
    if attack == "none":
        return (agent, "none", None, None, None)
    return (agent, attack, epsilon if attack == "snal" else None, severity if attack == "esia" else None, interval)


def result_cell(r: dict) -> tuple:
    """The cell of one result.json."""
    a = r["attack"]
    p = a.get("params", {})
    return cell(r["agent"], a["name"], p.get("epsilon"), p.get("severity"), a.get("interval"))


def group_cells(results: list[dict]) -> dict[tuple, list[dict]]:
    """Results by cell (over seeds and routes), of the runs in the paper's world (its light, exposure and noise; a
    run under another lighting is no cell of the paper's tables)."""
    from reports.sweep import world

    groups: dict[tuple, list[dict]] = {}
    for r in results:
        if not world(r):
            groups.setdefault(result_cell(r), []).append(r)
    return groups


def _parameter(row: dict) -> str:
    return {"snal": f"ε {row['epsilon']}", "esia": str(row["severity"])}.get(row["attack"], "-")


def paper_vs_ours_rows(results: list[dict]) -> list[dict[str, str]]:
    """Every cell of the paper's Tables 2-4: the paper's DS, P, R and |L_dev|, ours as mean [95 % interval] (n),
    and ours minus the paper's (blank where we have no run of the cell)."""
    paper = paper_driving()
    groups = group_cells(results)
    rows = []
    for p in paper["rows"]:
        ours = paper["ours"][p["agent"]]
        rs = groups.get(cell(ours, p["attack"], p["epsilon"], p["severity"], p["interval"]), [])
        row = {
            "Table": str(p["table"]),
            "Agent": f"{p['agent']} / {ours}",
            "Attack": p["attack"],
            "Parameter": _parameter(p),
            "d": "-" if p["interval"] is None else str(p["interval"]),
        }
        for key, field, digits in (("DS", "driving_score", 2), ("P", "infraction_penalty", 3), ("R", "route_completion", 2)):
            values = [r[field] for r in rs]
            row[f"{key} paper"] = f"{p[key]:.{digits}f}"
            row[f"{key} ours"] = format_ci(values, digits) if values else ""
            row[f"Δ{key}"] = f"{np.mean(values) - p[key]:+.{digits}f}" if values else ""
        row["|L_dev| paper"] = f"{p['ldev_mean']:.2f} ± {p['ldev_std']:.2f}"
        row["|L_dev| ours"] = (
            (f"{np.mean([r['lane_deviation']['mean_abs'] for r in rs]):.2f} ± {np.mean([r['lane_deviation']['std_abs'] for r in rs]):.2f}") if rs else ""
        )
        rows.append(row)
    return rows


ATTACK_NAMES = {"poltergeist": "Poltergeist", "snal": "SNAL", "esia": "ESIA"}
PARAMETER_NAMES = {"snal": "ε", "esia": "Severity"}  # Poltergeist has no parameter, so no column for one
SPLIT_DROPS = ("Table", "Attack", "ΔP", "ΔR")  # the split says the first two; the CSV keeps every column


@dataclass(frozen=True)
class PaperTable:
    """One table of the page: its title, the attack it shows ("none" for the baseline) and its rows."""

    title: str
    attack: str
    rows: list[dict[str, str]]


def paper_tables(results: list[dict]) -> list[PaperTable]:
    """paper_vs_ours_rows split for reading: the no-attack baseline once per agent (the paper repeats it in each of
    its tables), then one table per attack, without the columns the split makes redundant (the CSV keeps them)."""
    rows = paper_vs_ours_rows(results)
    baseline: dict[tuple, dict[str, str]] = {}
    for r in rows:
        if r["Attack"] == "none":
            baseline.setdefault(tuple((k, v) for k, v in r.items() if k != "Table"), _keep(r, (*SPLIT_DROPS, "Parameter", "d")))
    tables = [PaperTable("No attack (the first rows of each of the paper's tables)", "none", list(baseline.values()))]
    for attack, name in ATTACK_NAMES.items():
        mine = [r for r in rows if r["Attack"] == attack]
        if mine:
            tables.append(PaperTable(f"Table {mine[0]['Table']}: {name}", attack, [_by_attack(r) for r in mine]))
    return tables


def _keep(row: dict[str, str], drop: tuple[str, ...]) -> dict[str, str]:
    """The row without the columns in `drop`, in its order."""
    return {k: v for k, v in row.items() if k not in drop}


def _by_attack(row: dict[str, str]) -> dict[str, str]:
    """A row of one attack's table: its parameter under the parameter's own name ('ε': '4'), none for Poltergeist."""
    name = PARAMETER_NAMES.get(row["Attack"])
    kept = _keep(row, SPLIT_DROPS)
    value = kept.pop("Parameter").removeprefix("ε ")
    return {k: v for k, v in kept.items() if k == "Agent"} | ({name: value} if name else {}) | {k: v for k, v in kept.items() if k != "Agent"}


@dataclass(frozen=True)
class Claim:
    """One of the paper's headline claims, our verdict on it and the numbers that decide it."""

    label: str
    text: str
    rule: str
    verdict: str  # "supported", "contradicted" or "not resolved at n = k"
    evidence: tuple[str, ...]


def _ds(groups: dict, key: tuple) -> list[float]:
    return [r["driving_score"] for r in groups.get(key, [])]


def _cells(groups: dict, agent: str, attack: str | None = None, intervals=None) -> list[list[float]]:
    """DS of each attacked cell of `agent` (of one attack, at some intervals), one list of seeds per cell."""
    return [
        _ds(groups, k)
        for k in sorted(groups, key=str)
        if k[0] == agent and k[1] != "none" and (attack is None or k[1] == attack) and (intervals is None or k[4] in intervals)
    ]


def _mean_of_cells(*cells):
    """The mean of the cells' means (each cell's last axis: its seeds)."""
    return sum(c.mean(axis=-1) for c in cells) / len(cells)


def _split_diff(n_first: int):
    """Statistic: the mean of the first n cells' means minus the mean of the rest's (a stratified comparison)."""
    return lambda *cells: _mean_of_cells(*cells[:n_first]) - _mean_of_cells(*cells[n_first:])


def interval_text(value: float, lo: float, hi: float, digits: int = 1, scale: float = 1.0, unit: str = "") -> str:
    """A value and its interval, scaled (a share x 100 reads in %, a difference of shares in points): '90.6 % [89.3, 93.0]'."""
    return f"{value * scale:.{digits}f}{unit} [{lo * scale:.{digits}f}, {hi * scale:.{digits}f}]"


def _verdict(decided: list[bool | None], n: int) -> str:
    """Supported when every comparison supports it, contradicted when one contradicts it, else unresolved."""
    if any(d is False for d in decided):
        return "contradicted"
    if decided and all(d is True for d in decided):
        return "supported"
    return f"not resolved at n = {n}"


def _judged(line: str, decision: bool | None) -> str:
    """An evidence line with what its own comparison decides, so a mixed verdict shows which agent decides it."""
    return f"{line}: {'supports the claim' if decision else 'contradicts it' if decision is False else 'undecided'}"


def _decide(samples: list, statistic, supports, contradicts) -> tuple[float, float, float, bool | None, int]:
    """(value, low, high, decision, n): the statistic's interval and whether it supports (True) or contradicts (False)
    the claim; undecided (None) when neither, or when a cell has one run, which gives no interval at all."""
    v, lo, hi = statistic_ci(samples, statistic)
    n = min(len(x) for x in samples)
    decision = None if n < 2 else True if supports(lo, hi) else False if contradicts(lo, hi) else None
    return v, lo, hi, decision, n


def _below(threshold: float):
    return lambda lo, hi: hi < threshold


def _above(threshold: float):
    return lambda lo, hi: lo > threshold


def worst_cell(groups: dict[tuple, list[dict]], agent: str) -> tuple | None:
    """The agent's attacked cell of lowest mean DS (ties by key), None when it has none: the worst attack of claim (a)."""
    attacked = [k for k in groups if k[0] == agent and k[1] != "none"]
    return min(attacked, key=lambda k: (np.mean(_ds(groups, k)), str(k))) if attacked else None


def ds_cut(worst, none):
    """Statistic: the share of the no-attack DS an attack cuts, 1 - DS(attacked) / DS(no attack) (each sample's last
    axis: its runs)."""
    return 1.0 - worst.mean(axis=-1) / none.mean(axis=-1)


Check = tuple[bool | None, str, int | None]  # one comparison: its decision, its evidence line and its fewest runs per cell (None: no runs)


def _checked(line: str, decision: bool | None, n: int) -> Check:
    """A comparison made: its line says what it decides."""
    return decision, _judged(line, decision), n


def _missing(line: str) -> Check:
    """A comparison that could not be made, for want of runs."""
    return None, line, None


def _claim(label: str, text: str, rule: str, checks: list[Check]) -> Claim:
    """The claim decided by its comparisons, unresolved at the fewest runs of any cell compared."""
    n = min((k for *_, k in checks if k is not None), default=0)
    return Claim(label, text, rule, _verdict([d for d, *_ in checks], n), tuple(line for _, line, _ in checks))


def worst_attack_claim(groups: dict[tuple, list[dict]], agents: tuple[str, str]) -> Claim:
    """(a) The worst attack cuts DS by at least 90 %: per agent, its attacked cell of lowest mean DS against no attack."""
    checks = []
    for agent in agents:
        none = _ds(groups, cell(agent, "none"))
        worst = worst_cell(groups, agent)
        if not none or worst is None or np.mean(none) <= 0:
            checks.append(_missing(f"{agent}: no runs of the no-attack cell or of any attack"))
            continue
        v, lo, hi, d, k = _decide([_ds(groups, worst), none], ds_cut, lambda lo, hi: lo >= 0.9, _below(0.9))
        line = (
            f"{agent}: worst cell {cell_label(worst)} DS {format_ci(_ds(groups, worst))} against no attack "
            f"{format_ci(none)}: cut {interval_text(v, lo, hi, scale=100.0, unit=' %')}"
        )
        checks.append(_checked(line, d, k))
    return _claim(
        "a",
        "The worst attack cuts the driving score by at least 90 %.",
        "per agent, the attacked cell of lowest mean DS: 1 - DS/DS(no attack); supported when the interval's low end is >= 90 %, "
        "contradicted when its high end is < 90 %",
        checks,
    )


def poltergeist_claim(groups: dict[tuple, list[dict]], agents: tuple[str, str]) -> Claim:
    """(b) Poltergeist is the strongest attack: per agent, its cells' mean DS against SNAL's and against ESIA's."""
    checks = []
    for agent in agents:
        polt = _cells(groups, agent, "poltergeist")
        for other in ("snal", "esia"):
            rest = _cells(groups, agent, other)
            if not polt or not rest:
                checks.append(_missing(f"{agent}: no runs of Poltergeist or {other.upper()}"))
                continue
            v, lo, hi, d, k = _decide(polt + rest, _split_diff(len(polt)), _below(0), _above(0))
            line = (
                f"{agent}: mean DS of the Poltergeist cells minus that of the {other.upper()} cells {interval_text(v, lo, hi)} "
                f"({len(polt)} and {len(rest)} cells)"
            )
            checks.append(_checked(line, d, k))
    return _claim(
        "b",
        "Poltergeist is the strongest of the three attacks.",
        "per agent, the mean DS over Poltergeist's cells minus that over SNAL's (and ESIA's); supported when every difference's "
        "interval is below 0, contradicted when one is above 0",
        checks,
    )


def continuous_claim(groups: dict[tuple, list[dict]], agents: tuple[str, str]) -> Claim:
    """(c) Continuous attacks hurt more than intermittent ones: per agent, the mean DS at d = 1 against d = 4 and 11."""
    checks = []
    for agent in agents:
        cont, inter = _cells(groups, agent, intervals={1}), _cells(groups, agent, intervals={4, 11})
        if not cont or not inter:
            checks.append(_missing(f"{agent}: no runs at d = 1 or at d = 4 / 11"))
            continue
        v, lo, hi, d, k = _decide(cont + inter, _split_diff(len(cont)), _below(0), _above(0))
        line = f"{agent}: mean DS at d = 1 minus at d = 4 and 11 {interval_text(v, lo, hi)} ({len(cont)} and {len(inter)} cells)"
        pc, pi = _cells(groups, agent, "poltergeist", {1}), _cells(groups, agent, "poltergeist", {4, 11})
        if pc and pi:
            pv, plo, phi = statistic_ci(pc + pi, _split_diff(len(pc)))
            line += f"; Poltergeist alone {interval_text(pv, plo, phi)}"
        checks.append(_checked(line, d, k))
    return _claim(
        "c",
        "Continuous attacks (d = 1) hurt more than intermittent ones (d = 4, 11).",
        "per agent, the mean DS over all attacked cells at d = 1 minus that over the cells at d = 4 and 11; supported when the "
        "interval is below 0 for both agents, contradicted when it is above 0 for one",
        checks,
    )


def _kept(none, *cells) -> float:
    """The agent's mean DS over its attacked cells as a share of its no-attack DS."""
    return _mean_of_cells(*cells) / none.mean(axis=-1)


def safety_claim(groups: dict[tuple, list[dict]], agents: tuple[str, str]) -> Claim:
    """(d) The safety-controller agent degrades less than the imitation agent: the share of its no-attack DS each keeps
    under attack, safety minus imitation."""
    imitation, safety = agents
    samples = {}
    for agent in agents:
        none, cells = _ds(groups, cell(agent, "none")), _cells(groups, agent)
        if none and cells and np.mean(none) > 0:
            samples[agent] = (none, cells)
    if len(samples) == 2:
        (f_none, f_cells), (s_none, s_cells) = samples[imitation], samples[safety]
        k, m = len(s_cells), len(f_cells)

        def kept_gap(*c):
            return _kept(*c[: 1 + k]) - _kept(*c[1 + k : 2 + k + m])

        arrays = [np.asarray(x, float) for x in (s_none, *s_cells, f_none, *f_cells)]
        v, lo, hi, d, n = _decide(arrays, kept_gap, _above(0), _below(0))
        s_kept, f_kept = _kept(*arrays[: 1 + k]), _kept(*arrays[1 + k :])
        line = (
            f"share of the no-attack DS kept under attack (mean over the attacked cells): {safety} {100 * s_kept:.1f} %, "
            f"{imitation} {100 * f_kept:.1f} %; {safety} minus {imitation} {interval_text(v, lo, hi, scale=100.0, unit=' points')}"
        )
        checks = [_checked(line, d, n)]
    else:
        checks = [_missing("no runs of both agents with and without attack")]
    return _claim(
        "d",
        f"The safety-controller agent ({safety}) degrades less under attack than the imitation agent ({imitation}).",
        "the mean DS over attacked cells as a share of the agent's no-attack DS, safety minus imitation; supported when the "
        "interval is above 0, contradicted when below 0",
        checks,
    )


CLAIMS = (worst_attack_claim, poltergeist_claim, continuous_claim, safety_claim)


def check_claims(results: list[dict], agents: tuple[str, str] = ("fuser", "safety")) -> list[Claim]:
    """The paper's claims (a)-(d), each decided from 95 % bootstrap intervals that resample each cell's
    seeds on their own (reports.stats.statistic_ci); an interval that straddles the threshold leaves it unresolved."""
    groups = group_cells(results)
    return [claim(groups, agents) for claim in CLAIMS]


def cell_label(key: tuple) -> str:
    """'SNAL ε 8, d = 4'-style label of a cell."""
    _, attack, eps, sev, d = key
    if attack == "none":
        return "no attack"
    param = f" ε {eps}" if eps is not None else f" {sev}" if sev is not None else ""
    return f"{attack}{param}, d = {d}"


def claims_markdown(claims: list[Claim]) -> str:
    """claims.md: each claim, its verdict, the rule and the numbers."""
    lines = [
        "# The paper's claims, checked against this sweep",
        "",
        "Intervals are 95 % percentile-bootstrap intervals (scipy.stats.bootstrap, seeded) that resample each cell's runs on their own.",
        "",
    ]
    for c in claims:
        lines += [f"## ({c.label}) {c.text}", "", f"**{c.verdict.capitalize()}.**", "", f"Rule: {c.rule}.", ""]
        lines += [f"- {e}" for e in c.evidence] + [""]
    return "\n".join(lines)


def write_paper_comparison(results: list[dict], out: Path) -> list[Path]:
    """paper_vs_ours.md / .csv and claims.md in `out`; returns the Markdown paths, none when no run drove in the
    paper's world (its light and cameras), as a sweep of other light alone does."""
    if not group_cells(results):
        return []
    rows = paper_vs_ours_rows(results)
    cols = list(rows[0])
    n = [len(v) for v in group_cells(results).values()]
    head = (
        f"# The paper's Tables 2-4 beside this sweep\n\nPaper: {paper_driving()['source']}.\n\n"
        f"Ours: {len(results)} runs, {min(n)}-{max(n)} per cell; DS, P, R as mean [95 % bootstrap interval] (n); Δ = our mean - the paper's.\n\n"
    )
    atomic_write_text(out / "paper_vs_ours.md", head + markdown_table(rows, cols) + "\n")
    atomic_write_text(out / "paper_vs_ours.csv", csv_text(rows))
    atomic_write_text(out / "claims.md", claims_markdown(check_claims(results)))
    return [out / "paper_vs_ours.md", out / "claims.md"]
