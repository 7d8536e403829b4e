"""Published studies: reports.publish turns a sweep folder into results/STUDY, reports.findings renders docs/results.md
from results/ alone, and the committed page is that render."""

import json
import re
import shutil

import pytest

from core.infractions import Infraction
from core.provenance import REPO, file_digest
from reports.findings import render, stale_files
from reports.publish import PublishError, publish

WEIGHTS = "agents/fuser/weights.safetensors"


def result(agent="fuser", attack="none", interval=1, seed=0, ds=100.0, weights=None, date="2026-12-20T10:00:00Z", **params):
    """A result.json with the keys the tables read."""
    return {
        "agent": agent,
        "route": "town1/route0",
        "seed": seed,
        "attack": {"name": attack, "interval": interval if attack != "none" else None, "params": params},
        "driving_score": ds,
        "route_completion": ds,
        "route_length_m": 1000.0,
        "infraction_penalty": 1.0,
        "status": "completed",
        "lane_deviation": {"mean_abs": 0.2, "std_abs": 0.1},
        "infractions": {k.value: [] for k in Infraction},
        "outside_route_lanes_pct": 0.0,
        "route_deviation": False,
        "vehicle_blocked": False,
        "route_timeout": False,
        "learned_files": {WEIGHTS: weights or file_digest(REPO / WEIGHTS)},
        "provenance": {
            "commit": "a" * 40,
            "dirty": False,
            "date": date,
            "python": "3.11.7",
            "platform": "linux-x86_64",
            "requirements_sha256": "b" * 64,
            "packages": {},
            "cpu": {"model": "CPU", "simd_flags": [], "pins": {}},
        },
        "wall_seconds": 60.0,
    }


def sweep_folder(tmp_path, results):
    src = tmp_path / "sweep"
    for r in results:
        name = f"{r['agent']}_{r['attack']['name']}_d{r['attack']['interval']}_s{r['seed']}"
        (src / name).mkdir(parents=True)
        (src / name / "result.json").write_text(json.dumps(r))
        (src / name / "trace.npz").write_bytes(b"not published")
    (src / "table2_poltergeist.md").write_text("| a |\n")
    (src / "figure4.png").write_bytes(b"png")
    (src / "sweep_log.jsonl").write_text(json.dumps({"command": "python -m testbed.sweep --preset paper --seeds 0", "wall_seconds": 3600.0}) + "\n")
    return src


def test_publish_keeps_results_and_tables_and_says_how_they_were_made(tmp_path):
    runs = [result(seed=0, date="2026-12-20T11:00:00Z"), result(attack="poltergeist", ds=10.0, seed=0, date="2026-12-20T10:00:00Z")]
    dest = tmp_path / "results" / "paper"
    info = publish(sweep_folder(tmp_path, runs), dest, planned=38)
    published = sorted(p.relative_to(dest).as_posix() for p in dest.rglob("*") if p.is_file())
    assert "figure4.png" not in published and "runs/fuser_poltergeist_d1_s0/trace.npz" not in published
    assert {"manifest.json", "runs/fuser_none_dNone_s0/result.json", "runs/fuser_poltergeist_d1_s0/result.json"} <= set(published)
    assert (dest / "table2_poltergeist.md").read_text() != "| a |\n"  # the tables are made again over the study's runs
    assert "2 runs" in (dest / "paper_vs_ours.md").read_text()
    assert info["runs"] == 2 and info["planned_runs"] == 38 and info["wall_seconds"] == 3600.0 and info["run_seconds"] == 120.0
    assert info["learned_files"] == {WEIGHTS: file_digest(REPO / WEIGHTS)} and info["commits"] == ["a" * 40]
    assert (info["first_run"], info["last_run"]) == ("2026-12-20T10:00:00Z", "2026-12-20T11:00:00Z")
    assert json.loads((dest / "manifest.json").read_text()) == info


def test_a_study_resumed_in_a_fresh_folder_keeps_its_earlier_commands_and_wall_time(tmp_path):
    dest = tmp_path / "results" / "paper"
    first = sweep_folder(tmp_path, [result(seed=0)])
    (first / "sweep_log.jsonl").write_text(json.dumps({"command": "sweep seed 0", "started": "2026-12-20T10:00:00Z", "wall_seconds": 3600.0}) + "\n")
    publish(first, dest, planned=2)
    publish(first, dest, planned=2)  # published twice: counted once
    second = tmp_path / "resumed"
    shutil.copytree(first, second)  # the finished runs carried over, a log of its own
    (second / "sweep_log.jsonl").write_text(json.dumps({"command": "sweep seed 1", "started": "2026-12-21T10:00:00Z", "wall_seconds": 600.0}) + "\n")
    info = publish(second, dest, planned=2)
    assert info["commands"] == ["sweep seed 0", "sweep seed 1"] and info["wall_seconds"] == 4200.0


def test_a_study_is_not_published_onto_itself(tmp_path):
    dest = tmp_path / "results" / "paper"
    publish(sweep_folder(tmp_path, [result()]), dest, planned=1)
    with pytest.raises(PublishError, match="the study folder itself"):
        publish(dest, dest, planned=1)
    assert (dest / "manifest.json").is_file()


def test_a_study_of_two_weights_is_refused(tmp_path):
    with pytest.raises(PublishError, match="two versions"):
        publish(sweep_folder(tmp_path, [result(seed=0), result(seed=1, weights="0" * 64)]), tmp_path / "out", planned=2)


def test_the_render_marks_partial_and_stale_studies(tmp_path):
    publish(sweep_folder(tmp_path, [result(seed=s) for s in (0, 1)]), tmp_path / "results" / "paper", planned=4)
    text, figures = render(tmp_path / "results")
    assert "## The paper's attack grid (Tables 2-4 and claims a-d) (partial: 2 of 4 runs)\n" in text
    assert "Not published yet: `python -m testbed.sweep --preset leaderboard`, then `python -m reports.publish FOLDER results/leaderboard" in text
    assert set(figures) == {"paper_ds.png"}
    assert "| 100.00 [100.00, 100.00] (n=2) |" in text  # our no-attack DS in the paper-vs-ours table
    old = tmp_path / "old"
    publish(sweep_folder(old, [result(seed=0, weights="0" * 64)]), tmp_path / "results" / "paper", planned=1)
    manifest = json.loads((tmp_path / "results" / "paper" / "manifest.json").read_text())
    assert stale_files(manifest) == [WEIGHTS]
    assert f"(stale: made with other {WEIGHTS} than the shipped)" in render(tmp_path / "results")[0]


def test_the_committed_results_page_is_the_render_of_results():
    """docs/results.md cannot drift from results/: refresh it with `python -m reports.findings`."""
    text, _ = render(REPO / "results")
    assert (REPO / "docs" / "results.md").read_text() == text, "docs/results.md is not the render of results/: run python -m reports.findings"


def findings_section(text: str) -> str:
    """The page's Findings section, heading to the next section."""
    return text[text.index("## Findings\n") :].split("\n## ")[0]


def flat(text: str) -> str:
    """Markdown text with its line breaks and indents as the single spaces a reader sees."""
    return " ".join(text.split())


NUMBER = r"(?<![\w.])\d+(?:\.\d+)?(?![\w.])"


def test_the_readme_headlines_point_to_the_findings_and_quote_no_number_of_their_own():
    """The README's headlines are a few bullets that link to the rendered findings; a number they quote is one the
    findings show, not one typed by hand."""
    readme = (REPO / "README.md").read_text()
    headlines = readme[readme.index("Headlines (") :].split("\n## ")[0]
    bullets = [line for line in headlines.splitlines() if line.startswith("- ")]
    shown = set(re.findall(NUMBER, findings_section((REPO / "docs" / "results.md").read_text())))
    assert "(docs/results.md#findings)" in headlines and 3 <= len(bullets) <= 5
    assert set(re.findall(NUMBER, headlines)) <= shown, f"not in the findings: {sorted(set(re.findall(NUMBER, headlines)) - shown)}"


def test_the_findings_come_first_and_are_computed_from_the_studies(tmp_path):
    """Change a run's driving score and the headline's number changes with it; a study not published says so."""

    def page(polt_ds: float) -> str:
        runs = [result(seed=s) for s in (0, 1)] + [result(attack="poltergeist", ds=polt_ds + s, seed=s) for s in (0, 1)]
        shutil.rmtree(tmp_path / "results", ignore_errors=True)
        shutil.rmtree(tmp_path / "sweep", ignore_errors=True)
        publish(sweep_folder(tmp_path, runs), tmp_path / "results" / "paper", planned=4)
        return render(tmp_path / "results")[0]

    first, second = flat(findings_section(page(10.0))), flat(findings_section(page(30.0)))
    assert page(10.0).startswith("# Results\n\n## Findings\n")
    assert "takes `fuser` to DS 10.50 [10.00, 11.00] (n=2) from 100.00 [100.00, 100.00] (n=2) unattacked, a cut of 89.5 % [89.0, 90.0]" in first
    assert "takes `fuser` to DS 30.50 [30.00, 31.00] (n=2)" in second and "10.50" not in second
    assert "- **[Clean driving](#clean-driving-the-leaderboard)**: not published yet." in second
    assert "Benign" not in first  # an optional study is left out until it is published


def test_a_partial_study_says_so_in_its_headlines(tmp_path):
    publish(sweep_folder(tmp_path, [result(seed=0), result(attack="poltergeist", ds=10.0)]), tmp_path / "results" / "paper", planned=38)
    section = flat(findings_section(render(tmp_path / "results")[0]))
    assert "- **[The paper's claims](#the-papers-claims)** (partial: 2 of 38 runs): " in section


def gated_run(agent, attack, fallback, ds, seed=0, interval=1, delay=1.0, evaded=0.0):
    """A run of the gate study: ungated (fallback none) or gated, with what the gate recorded."""
    r = result(agent=agent, attack=attack, interval=interval, seed=seed, ds=ds)
    r["fallback"] = fallback
    if fallback != "none" and attack != "none":
        r |= {
            "detection_delay": {"mean_frames": delay, "missed": 0, "bursts": 1},
            "attacked_frames_withheld": 1.0 - evaded,
            "attacked_frames_unflagged": evaded,
        }
    return r


def test_the_gate_headline_names_the_fallback_that_keeps_the_most(tmp_path):
    from reports.findings import Study, gate_detection_finding, gate_fallback_finding

    runs = [gated_run("fuser", "poltergeist", "none", 20.0, s) for s in (0, 1)]
    runs += [gated_run("fuser", "poltergeist", "brake", 19.0, s) for s in (0, 1)] + [
        gated_run("fuser", "poltergeist", "lidar", 80.0 + 10 * s, s) for s in (0, 1)
    ]
    runs += [gated_run("fuser", "snal", f, 100.0, s, evaded=0.5) for f in ("none", "brake", "lidar") for s in (0, 1)]
    study = Study("gated", {}, runs, {})
    text = gate_fallback_finding(study, {})
    assert text.startswith(
        "`lidar` keeps the most DS of the gate's fallbacks: a mean of 92.50 over the 2 attacked configurations every fallback ran, "
        "against 60.00 ungated (`brake` 59.50)"
    )
    assert "`fuser` 85.00 ± 5.00 under poltergeist d=1 (ungated 20.00 ± 0.00)" in text
    assert "poltergeist 1.00 frames, 0.000 evaded; snal 1.00 frames, 0.500 evaded." in gate_detection_finding(study, {})


def _benign_study(ds_by_light: dict[str, float], onsets_by_light: dict[str, list[int]]):
    from reports.findings import Study

    runs = []
    for light, ds in ds_by_light.items():
        r = result(ds=ds)
        r["spec"], r["watch"] = {"lighting": light}, {"rule": {"threshold": 0.999, "confirm": 2, "window": 5}, "onsets": onsets_by_light.get(light, [])}
        runs.append(r)
    return Study("benign", {}, runs, {})


def test_the_benign_headline_is_the_largest_drop_from_noon():
    from reports.findings import benign_finding

    text = benign_finding(_benign_study({"noon": 100.0, "dusk": 70.0, "morning": 95.0}, {"dusk": [5]}), {})
    assert text == (
        "the largest drop from noon is `fuser`'s at dusk in town1, ΔDS -30.00 (n=1); the gate's alarm rule fired once in 2.6 km of watched, unattacked driving."
    )


def test_without_a_drop_the_benign_headline_says_so_and_names_the_largest_change_and_where_alarms_fired():
    from reports.findings import benign_finding

    text = benign_finding(_benign_study({"noon": 50.0, "dusk": 50.0, "overcast": 100.0, "morning": 50.0}, {"overcast": [5, 9, 40], "noon": [7]}), {})
    assert text == (
        "no other light lowers a mean DS below noon's; the largest change is `fuser`'s at overcast in town1, ΔDS 50.00 (n=1); "
        "the gate's alarm rule fired 4 times in 2.5 km of watched, unattacked driving, 3 of them at overcast (1.0 km)."
    )


def test_the_commands_of_a_study_take_one_line_and_the_manifest_has_the_rest():
    from reports.findings import made_how

    m = {"commands": [f"python -m testbed.sweep --preset gated --seeds {s} --out /home/me/ad2/runs/sweep" for s in range(8)], "commits": ["a" * 40]}
    text = made_how(m, "../results/gated/manifest.json")
    assert text.startswith(
        "Made by `python -m testbed.sweep --preset gated --seeds 0 --out runs/sweep` and 7 more ([manifest.json](../results/gated/manifest.json)) at commit"
    )
    assert "--seeds 1" not in text


def test_long_prose_is_set_a_sentence_a_line_and_keeps_its_markup():
    """A line over the limits is split at sentences (and a long sentence between words), never inside a code span and
    never so that a line starts a list, a quote or a heading; Markdown joins the lines back into the same paragraph."""
    from reports.findings import SENTENCE_LIMIT, WIDTH, reflow

    words = " ".join(f"word{i}" for i in range(60))
    text = f"First sentence with `a code span that must stay whole` here. Second one - with a dash {words} + plus # hash > quote 1. one {words}."
    lines = reflow(text).split("\n")
    assert lines[0] == "First sentence with `a code span that must stay whole` here." and lines[1].startswith("Second one - with")
    assert all(len(line) <= max(WIDTH, SENTENCE_LIMIT) for line in lines) and " ".join(lines) == text
    assert not any(re.match(r"[-+#>]|\d+\.", line) for line in lines[1:])
    item = reflow(f"- An item. Then {words} {words}.").split("\n")
    assert item[0] == "- An item." and all(line.startswith("  ") for line in item[1:])
    assert reflow("| a table row " + words * 3 + " |") == "| a table row " + words * 3 + " |"


def test_no_line_of_the_results_page_is_long():
    """docs/results.md reads in an editor and a diff: no line over 400 characters, tables included."""
    lines = (REPO / "docs" / "results.md").read_text().splitlines()
    long = [(n + 1, len(line)) for n, line in enumerate(lines) if len(line) > 400]
    assert not long, f"lines (number, length) over 400 characters: {long}"


def test_every_link_within_the_results_page_finds_its_heading():
    from reports.findings import anchor

    text = (REPO / "docs" / "results.md").read_text()
    headings = [anchor(line) for line in text.splitlines() if line.startswith("#")]
    links = set(re.findall(r"\]\(#([^)]+)\)", text))
    assert links and links <= set(headings), sorted(links - set(headings))
    assert len({h for h in headings if h in links}) == len([h for h in headings if h in links])  # each target once


def test_the_gate_tables_show_the_columns_a_reader_compares_and_link_the_rest():
    from reports.findings import GATE_COLUMNS

    text = (REPO / "docs" / "results.md").read_text()
    section = text[text.index("## The detector gate") :].split("\n## ")[0]
    heads = [line for line in section.splitlines() if line.startswith("| Agent |")]
    assert heads and all(h == "| " + " | ".join(GATE_COLUMNS) + " |" for h in heads)
    assert len(heads) == section.count("Every column: [gate_") == len(re.findall(r"\(\.\./results/gated/gate_\w+\.csv\)", section))


def test_the_papers_tables_show_the_no_attack_rows_once():
    text = (REPO / "docs" / "results.md").read_text()
    section = text[text.index("### The paper's Tables 2-4 beside ours") :].split("\n## ")[0]
    rows = [line for line in section.splitlines() if line.startswith("| ") and "---" not in line and not line.startswith("| Agent")]
    assert [t for t in re.findall(r"^#### (.+)$", section, re.M)] == [
        "No attack (the first rows of each of the paper's tables)",
        "Table 2: Poltergeist",
        "Table 3: SNAL",
        "Table 4: ESIA",
    ]
    assert len(rows) == len(set(rows)) == 2 + 6 + 12 + 18


def test_a_detection_evaluation_is_published_as_is_and_rendered_with_its_tables(tmp_path):
    from reports.publish import evaluation_manifest

    per_class = {c: {"auc": 0.99, "tpr": 0.98, "fpr": 0.01} for c in ("benign", "poltergeist", "snal", "esia")}
    metrics = {"ad2": {"accuracy": 0.987, "per_class": per_class, "parameters": 1102532, "ms_per_instance": 4.2, "input": "48x80"}}
    tamper = {"ad2": {"threshold": 0.999, "benign_fpr": 0.004, "tpr": {"blackout": 0.93, "freeze": 0.41}}}
    src = tmp_path / "eval"
    src.mkdir()
    (src / "metrics.json").write_text(json.dumps(metrics))
    (src / "tamper_metrics.json").write_text(json.dumps(tamper))
    (src / "table5.md").write_text("| table |\n")
    (src / "roc.png").write_bytes(b"png")
    shipped = {"detectors/ad2.safetensors": file_digest(REPO / "detectors/ad2.safetensors")}
    manifest = evaluation_manifest(study="detection", command="python -m detectors.evaluate --tamper", learned_files=shipped, wall_seconds=90.0, inputs={})
    (src / "manifest.json").write_text(json.dumps(manifest))
    results = tmp_path / "results"
    publish(src, results / "detection", planned=1)
    assert sorted(p.name for p in (results / "detection").iterdir()) == ["manifest.json", "metrics.json", "table5.md", "tamper_metrics.json"]  # no figures
    text, _ = render(results)
    section = text[text.index("## Detection offline") :]
    assert "stale" not in section.splitlines()[0] and "partial" not in section.splitlines()[0] and "python -m detectors.evaluate --tamper" in section
    assert "| AD² | 0.987 / " in section and "| AD² | 0.004 | 0.930 | 0.410 |" in section and "TPR blackout" in section


def test_runs_under_another_light_are_their_own_rows_and_no_cell_of_the_papers():
    from reports.paper import group_cells
    from reports.sweep import summary_rows

    noon, dusk = result(attack="poltergeist", ds=10.0), result(attack="poltergeist", ds=90.0)
    noon["spec"], dusk["spec"] = {"lighting": "noon"}, {"lighting": "dusk", "exposure": 1.0}
    rows = summary_rows([noon, dusk], "poltergeist")
    assert [r["Attack"] for r in rows] == ["poltergeist", "poltergeist, lighting dusk"] and [r["DS"][:5] for r in rows] == ["10.00", "90.00"]
    assert [len(v) for v in group_cells([noon, dusk]).values()] == [1]


def test_commands_are_shown_as_typed_in_the_checkout():
    """A manifest's absolute paths into runs/, data/ or results/ lose the machine's prefix; others stay."""
    from reports.findings import relative_paths

    assert relative_paths("python -m testbed.sweep --out /home/me/ad2/runs/sweep_paper") == "python -m testbed.sweep --out runs/sweep_paper"
    assert relative_paths("x --data=/a/data/one,/a/data/two") == "x --data=data/one,data/two"
    assert relative_paths("/usr/bin/python x --out runs/y") == "/usr/bin/python x --out runs/y"


def test_a_leaderboard_study_renders_one_row_per_agent_and_town_group(tmp_path):
    src = tmp_path / "sweep"
    routes = {"town1/route0": 1000.0, "town1/route1": 600.0, "seed1000/route0": 800.0}
    for agent in ("fuser", "expert"):
        for route, length in routes.items():
            r = result(agent=agent, ds=50.0 if (agent, route) == ("fuser", "town1/route1") else 100.0)
            r["route"], r["route_length_m"] = route, length
            if agent == "expert":
                r["learned_files"] = {}
            (src / f"{agent}_{route.replace('/', '_')}").mkdir(parents=True)
            (src / f"{agent}_{route.replace('/', '_')}" / "result.json").write_text(json.dumps(r))
    publish(src, tmp_path / "results" / "leaderboard", planned=6)
    assert (tmp_path / "results" / "leaderboard" / "leaderboard.csv").is_file()
    text, figures = render(tmp_path / "results")
    figures["leaderboard_ds.png"](tmp_path / "leaderboard_ds.png")
    assert (tmp_path / "leaderboard_ds.png").read_bytes()[:4] == b"\x89PNG"
    section = text.split("## Clean driving: the leaderboard")[1].split("\n## ")[0]
    rows = [line for line in section.splitlines() if line.startswith("| ") and not line.startswith("| Agent") and "---" not in line]
    assert [row.split(" | ")[:4] for row in rows] == [
        ["| expert", "town1", "2", "2"],
        ["| fuser", "town1", "2", "2"],
        ["| expert", "held-out", "1", "1"],
        ["| fuser", "held-out", "1", "1"],
    ]
    assert "| 75.00 [50.00, 100.00] (n=2) |" in rows[1] and "| 1.3 |" in rows[1]  # fuser on town1: DS mean, km = 1.0 + 0.3


def test_the_published_studies_stay_small_enough_for_the_repository():
    """results/ is data every clone carries: under 20 MB, as its files' bytes."""
    size = sum(p.stat().st_size for p in (REPO / "results").rglob("*") if p.is_file())
    assert size < 20e6, f"results/ holds {size / 1e6:.1f} MB"


def test_an_epsilon_recorded_as_a_float_is_labelled_as_snals():
    from reports.sweep import config_label

    adaptive, snal = result(attack="adaptive", epsilon=8.0), result(attack="snal", epsilon=8)
    assert config_label(adaptive) == "adaptive 8 d=1" and config_label(snal) == "snal 8 d=1"
