"""The paper's Tables 2-4 as transcribed in reports/paper_driving.json, paper_vs_ours and the claims check."""

import re
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import bootstrap

from reports.paper import check_claims, paper_driving, paper_tables, paper_vs_ours_rows, write_paper_comparison
from reports.stats import RESAMPLES, statistic_ci

EXCERPT = Path(__file__).with_name("paper_tables_2_4.tex")  # the three tables' LaTeX, verbatim from the seed paper
SEED_PAPER = sorted((Path(__file__).resolve().parents[3] / "shared" / "seed").glob("000_*.txt"))


def parse_tables(tex: str) -> list[dict]:
    """Every data row of the LaTeX tables: table number, agent, attack, parameter, d, DS, P, R, |L_dev| mean and std."""
    rows, table, agent, attack = [], 1, None, None
    for line in tex.splitlines():
        if r"\begin{tabular}" in line:
            table += 1
        m = re.search(r"\{(Transfuser|Interfuser)\}", line)
        if m:
            agent = m.group(1).lower()
        m = re.search(r"\{(Poltergeist|SNAL|ESIA)\}", line)
        if m:
            attack = m.group(1).lower()
        if r"\\" not in line or "pm" not in line:
            continue
        cells = [re.sub(r"\\multirow\{\d+\}\{[^}]*\}\{([^}]*)\}", r"\1", c).strip() for c in line.split(r"\\")[0].split("&")]
        if not re.fullmatch(r"[\d.]+", cells[-4]):
            continue  # the header row
        ldev = re.findall(r"[\d.]+", cells[-1].replace(r"\pm", " "))
        ds, p, r = (float(c) for c in cells[-4:-1])
        head = [c for c in cells[:-4] if c]
        if "None" in head:
            row = {"attack": "none", "epsilon": None, "severity": None, "interval": None}
        else:
            param, d = head[-2:] if table > 2 else (None, head[-1])
            row = {"attack": attack, "epsilon": int(param) if attack == "snal" else None, "severity": param if attack == "esia" else None, "interval": int(d)}
        rows.append({"table": table, "agent": agent, **row, "DS": ds, "P": p, "R": r, "ldev_mean": float(ldev[0]), "ldev_std": float(ldev[1])})
    return rows


def test_excerpt_is_the_seed_papers_text():
    if not SEED_PAPER:
        pytest.skip("the seed paper is not beside this checkout (../shared/seed)")
    assert EXCERPT.read_text() in SEED_PAPER[0].read_text()


def test_transcription_matches_the_papers_tables():
    """Every cell of Tables 2-4, read from the paper's LaTeX, equals the data file (8 + 14 + 20 rows)."""
    parsed = parse_tables(EXCERPT.read_text())
    rows = paper_driving()["rows"]
    assert [sum(r["table"] == t for r in parsed) for t in (2, 3, 4)] == [8, 14, 20]
    assert sorted(parsed, key=str) == sorted(rows, key=str)
    spot = {(r["table"], r["agent"], r["attack"], r["epsilon"], r["severity"], r["interval"]): r for r in rows}
    assert spot[(2, "transfuser", "poltergeist", None, None, 1)]["DS"] == 0.1263
    assert spot[(3, "transfuser", "snal", 4, None, 4)]["R"] == 38.0392
    assert spot[(4, "interfuser", "esia", None, "high", 4)]["ldev_std"] == 0.32


def result(agent, attack="none", ds=100.0, seed=0, interval=1, epsilon=None, severity=None):
    params = {k: v for k, v in (("epsilon", epsilon), ("severity", severity)) if v is not None}
    return {
        "agent": agent,
        "seed": seed,
        "attack": {"name": attack, "interval": interval, "params": params},
        "driving_score": ds,
        "infraction_penalty": ds / 100,
        "route_completion": 100.0,
        "status": "completed",
        "lane_deviation": {"mean_abs": 0.1, "std_abs": 0.05},
    }


def test_paper_vs_ours_has_every_cell(tmp_path):
    rs = [result("fuser", ds=v, seed=s) for s, v in enumerate((100.0, 80.0, 90.0))] + [result("safety", "poltergeist", 10.0, interval=4)]
    rows = paper_vs_ours_rows(rs)
    assert len(rows) == 42
    none = rows[0]
    assert none["Agent"] == "transfuser / fuser" and none["DS paper"] == "100.00"
    assert none["DS ours"].startswith("90.00 [") and none["DS ours"].endswith("(n=3)") and none["ΔDS"] == "-10.00"
    polt = next(r for r in rows if r["Agent"] == "interfuser / safety" and r["Attack"] == "poltergeist" and r["d"] == "4")
    assert polt["DS ours"] == "10.00 (n=1)" and polt["ΔDS"] == "-16.13" and polt["DS paper"] == "26.13"
    assert sum(r["DS ours"] == "" for r in rows) == 42 - 3 - 1  # three no-attack rows of fuser, one safety cell
    write_paper_comparison(rs, tmp_path)
    assert "| 2 | transfuser / fuser | none |" in (tmp_path / "paper_vs_ours.md").read_text()
    assert (tmp_path / "claims.md").read_text().count("## (") == 4


def test_a_sweep_of_other_light_alone_writes_no_paper_comparison(tmp_path):
    dusk = [{**result("fuser", seed=s), "spec": {"lighting": "dusk", "exposure": 1.0, "camera_noise": 0.0}} for s in range(2)]
    assert write_paper_comparison(dusk, tmp_path) == []
    assert not any(tmp_path.iterdir())


def test_the_split_tables_show_the_no_attack_rows_once_and_every_attacked_cell():
    """The page's tables: the no-attack baseline once per agent (the paper repeats it in Tables 2, 3 and 4), then one
    table per attack with no no-attack row, its parameter under its own name; the CSV keeps all 42 rows."""
    rs = [result("fuser", ds=v, seed=s) for s, v in enumerate((100.0, 80.0, 90.0))] + [result("safety", "snal", 10.0, interval=4, epsilon=8)]
    tables = paper_tables(rs)
    assert [(t.title, len(t.rows)) for t in tables] == [
        ("No attack (the first rows of each of the paper's tables)", 2),
        ("Table 2: Poltergeist", 6),
        ("Table 3: SNAL", 12),
        ("Table 4: ESIA", 18),
    ]
    baseline, polt, snal, esia = tables
    assert [r["Agent"] for r in baseline.rows] == ["transfuser / fuser", "interfuser / safety"] and baseline.rows[0]["DS ours"].startswith("90.00 [")
    assert all("Attack" not in r and "Table" not in r for t in tables for r in t.rows)
    assert list(polt.rows[0])[:3] == ["Agent", "d", "DS paper"] and list(snal.rows[0])[:3] == ["Agent", "ε", "d"] and list(esia.rows[0])[1] == "Severity"
    cell = next(r for r in snal.rows if r["Agent"] == "interfuser / safety" and (r["ε"], r["d"]) == ("8", "4"))
    assert cell["DS ours"] == "10.00 (n=1)" and cell["DS paper"] == "35.00"
    assert sum(len(t.rows) for t in tables) == len(paper_vs_ours_rows(rs)) - 4  # the four repeats of the no-attack rows


def test_statistic_ci_equals_scipy():
    a, b = np.array([10.0, 30.0, 20.0]), np.array([90.0, 100.0, 70.0, 95.0])
    v, lo, hi = statistic_ci([a, b], lambda x, y: x.mean(axis=-1) - y.mean(axis=-1))  # vectorised: each resample on a leading axis
    ref = bootstrap(
        (a, b), lambda x, y: x.mean() - y.mean(), n_resamples=RESAMPLES, method="percentile", vectorized=False, rng=np.random.default_rng(0)
    ).confidence_interval
    assert v == pytest.approx(20.0 - 88.75) and (lo, hi) == (ref.low, ref.high)


def grid(agent, none, polt, snal, esia):
    """Three seeds of each cell: no attack, Poltergeist at d 1/4/11, SNAL eps 4 and ESIA low at d 1/4/11 (DS per d)."""
    rs = []
    for s in range(3):
        rs.append(result(agent, ds=none[s], seed=s))
        for k, d in enumerate((1, 4, 11)):
            rs += [
                result(agent, "poltergeist", polt[k][s], s, d),
                result(agent, "snal", snal[k][s], s, d, epsilon=4),
                result(agent, "esia", esia[k][s], s, d, severity="low"),
            ]
    return rs


def test_claims_decided_from_the_intervals():
    """A grid built to support (a)-(c) and contradict (d): safety loses more of its DS than fuser."""
    fuser = grid("fuser", [100, 100, 100], [[0, 1, 2], [20, 30, 25], [40, 50, 45]], [[50, 60, 55]] * 3, [[70, 65, 60], [80, 85, 90], [75, 80, 85]])
    safety = grid("safety", [100, 95, 90], [[0, 0, 1], [5, 10, 8], [20, 25, 30]], [[30, 35, 40]] * 3, [[20, 30, 25], [40, 45, 50], [40, 30, 35]])
    claims = {c.label: c for c in check_claims(fuser + safety)}
    assert claims["a"].verdict == "supported", claims["a"].evidence
    assert claims["b"].verdict == "supported", claims["b"].evidence
    assert claims["c"].verdict == "supported", claims["c"].evidence
    assert claims["d"].verdict == "contradicted", claims["d"].evidence
    one_seed = [r for r in fuser + safety if r["seed"] == 0]
    assert all(c.verdict == "not resolved at n = 1" for c in check_claims(one_seed))


def test_a_mixed_verdict_says_which_agent_decides_it():
    """fuser's worst cell keeps 20-30 % of its DS (contradicts (a)); safety's keeps under 1 % (supports it)."""
    fuser = grid("fuser", [100, 100, 100], [[20, 25, 30], [40, 45, 50], [60, 65, 70]], [[50, 60, 55]] * 3, [[70, 65, 60], [80, 85, 90], [75, 80, 85]])
    safety = grid("safety", [100, 95, 90], [[0, 0, 1], [5, 10, 8], [20, 25, 30]], [[30, 35, 40]] * 3, [[20, 30, 25], [40, 45, 50], [40, 30, 35]])
    a = next(c for c in check_claims(fuser + safety) if c.label == "a")
    assert a.verdict == "contradicted"
    assert a.evidence[0].startswith("fuser:") and a.evidence[0].endswith(": contradicts it"), a.evidence
    assert a.evidence[1].startswith("safety:") and a.evidence[1].endswith(": supports the claim"), a.evidence
