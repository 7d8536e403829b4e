"""The benign-shift study: its preset, its table (each shifted light beside its noon twins, the per-km figures, the
interval, gaps), its section of the results page (there only once published), and the `watch` key a watched run
records, which is the gate's rule as detectors.false_alarms applies it to the same run's trace."""

import json

import numpy as np
import pytest

from core.infractions import Infraction
from core.provenance import REPO, file_digest
from reports.benign import benign_figure, benign_rows, write_benign
from reports.findings import render
from reports.publish import publish
from reports.stats import format_ci

WEIGHTS = "agents/fuser/weights.safetensors"
HEADING = "## Benign shift: clean driving and false alarms under other light"


def run(agent="fuser", route="town1/route0", lighting="noon", seed=0, ds=100.0, *, length=1000.0, completion=100.0, onsets=None, events=0, status="completed"):
    """A result.json of an unattacked benign run with the keys the table reads (`onsets`: watched, with these onsets)."""
    r = {
        "agent": agent,
        "route": route,
        "seed": seed,
        "spec": {"lighting": lighting},
        "attack": {"name": "none", "interval": None, "params": {}},
        "detector": "none" if onsets is None else "ad2",
        "fallback": "none",
        "driving_score": ds,
        "route_completion": completion,
        "route_length_m": length,
        "infraction_penalty": ds / completion if completion else 1.0,
        "status": status,
        "lane_deviation": {"mean_abs": 0.2, "std_abs": 0.1},
        "infractions": {k.value: [] for k in Infraction},
        "outside_route_lanes_pct": 0.0,
        "route_deviation": False,
        "vehicle_blocked": False,
        "route_timeout": False,
        "learned_files": {WEIGHTS: file_digest(REPO / WEIGHTS)},
        "provenance": {"commit": "a" * 40, "dirty": False, "date": "2026-12-20T10:00:00Z", "python": "3.11.7", "cpu": {"model": "CPU"}},
        "wall_seconds": 60.0,
    }
    r["infractions"]["red_light"] = [{"frame": 10 * i} for i in range(events)]
    if onsets is not None:
        r["watch"] = {"rule": {"threshold": 0.999, "confirm": 2, "window": 5}, "onsets": list(onsets), "onsets_per_km": 0.0}
    return r


def row(rows, agent="fuser", towns="town1", lighting="noon"):
    """The table's row of one cell."""
    (found,) = [r for r in rows if (r["Agent"], r["Towns"], r["Lighting"]) == (agent, towns, lighting)]
    return found


def test_the_preset_drives_three_agents_on_four_routes_under_four_lights_over_three_seeds_watched():
    from testbed.sweep import PRESET_DEFAULTS, PRESETS

    grid, defaults = PRESETS["benign"](), PRESET_DEFAULTS["benign"]
    assert [(c["attack"], c["lighting"]) for c in grid] == [("none", light) for light in ("noon", "morning", "overcast", "dusk")]
    assert defaults["agents"] == "expert,fuser,safety" and defaults["detector"] == "ad2" and defaults["seeds"] == "0,1,2"
    assert defaults["routes"] == "town1/route0,seed1000/route0,seed1001/route0,seed1002/route0"
    runs = len(defaults["agents"].split(",")) * len(defaults["routes"].split(",")) * len(grid) * len(defaults["seeds"].split(","))
    assert runs == 144


def test_a_shifted_cell_is_set_against_its_noon_twins_run_by_run():
    """ΔDS pairs each run with the noon run of its route and seed: a run without a twin is left out of it, and the
    difference is not that of the two cells' means."""
    noon = [run(seed=0, ds=100.0), run(seed=1, ds=60.0)]
    dusk = [run(lighting="dusk", seed=0, ds=90.0), run(lighting="dusk", seed=1, ds=40.0), run(lighting="dusk", seed=2, ds=10.0)]
    other_route = [run(route="town1/route1", lighting="dusk", seed=0, ds=0.0)]  # its route has no noon run
    rows = benign_rows(noon + dusk + other_route)
    assert row(rows, lighting="dusk")["ΔDS vs noon"] == format_ci([90.0 - 100.0, 40.0 - 60.0]) and "(n=2)" in row(rows, lighting="dusk")["ΔDS vs noon"]
    assert row(rows, lighting="dusk")["DS"] == format_ci([90.0, 40.0, 10.0, 0.0])
    assert row(rows)["ΔDS vs noon"] == "-"
    held_out = benign_rows([run(route="seed1000/route0", lighting="dusk", ds=50.0)])
    assert row(held_out, towns="held-out", lighting="dusk")["ΔDS vs noon"] == "no noon twin"


def test_ds_carries_the_bootstrap_interval_of_the_other_tables():
    rows = benign_rows([run(seed=s, ds=d) for s, d in enumerate((100.0, 50.0, 80.0))])
    assert row(rows)["DS"] == format_ci([100.0, 50.0, 80.0]) and row(rows)["DS"].startswith("76.67 [") and row(rows)["DS"].endswith("(n=3)")


def test_infractions_and_false_alarms_are_counted_over_the_km_driven():
    """km = route length x completion: 2000 m at 50 % and 1000 m at 100 % are 2 km; 3 infractions are 1.5 per km, and
    the onsets of the watched runs alone count against the watched runs' km."""
    runs = [
        run(seed=0, length=2000.0, completion=50.0, ds=50.0, events=1, onsets=[120, 300]),
        run(seed=1, length=1000.0, completion=100.0, events=2, onsets=[]),
        {**run(seed=2, length=4000.0, completion=100.0), "detector": "ad2"},  # recorded without `watch`: its km are not the false alarms'
    ]
    r = row(benign_rows(runs))
    assert r["km"] == "6.0" and r["infractions /km"] == f"{3 / 6:.2f}"
    assert r["false alarms /km"] == "1.00 (2 in 2.0 km)"
    assert r["R"] == f"{np.mean([50.0, 100.0, 100.0]):.2f}" and r["Runs"] == "3"
    unwatched = row(benign_rows([run()]))
    assert unwatched["false alarms /km"] == "-" and row(benign_rows([run(completion=0.0, ds=0.0)]))["infractions /km"] == "-"


def test_a_light_without_runs_is_a_row_marked_not_run_in_its_place():
    rows = benign_rows([run(), run(lighting="dusk"), run(agent="expert", lighting="morning")])
    assert [(r["Agent"], r["Lighting"], r["DS"]) for r in rows] == [
        ("expert", "noon", "not run"),
        ("expert", "morning", "100.00 (n=1)"),
        ("expert", "overcast", "not run"),
        ("expert", "dusk", "not run"),
        ("fuser", "noon", "100.00 (n=1)"),
        ("fuser", "morning", "not run"),
        ("fuser", "overcast", "not run"),
        ("fuser", "dusk", "100.00 (n=1)"),
    ]
    assert row(rows, agent="expert", lighting="morning")["ΔDS vs noon"] == "no noon twin"


def test_attacked_and_gated_runs_are_no_part_of_it(tmp_path):
    attacked = run(ds=0.0)
    attacked["attack"] = {"name": "snal", "interval": 1, "params": {"epsilon": 8}}
    gated = {**run(ds=0.0), "fallback": "brake"}
    assert row(benign_rows([run(), attacked, gated]))["DS"] == "100.00 (n=1)"
    md = write_benign([run(), attacked], tmp_path).read_text()
    assert md.startswith("# Benign shift") and md.count("\n| fuser ") == 4 and (tmp_path / "benign.csv").read_text().startswith("Agent,Detector,Towns,")


def sweep_folder(tmp_path, results):
    """A sweep folder holding these runs and its log, as `--preset benign` leaves it."""
    src = tmp_path / "sweep"
    for r in results:
        folder = src / r["route"].replace("/", "-") / f"{r['agent']}-ad2_none_{r['spec']['lighting']}_s{r['seed']}"
        folder.mkdir(parents=True)
        (folder / "result.json").write_text(json.dumps(r))
    (src / "sweep_log.jsonl").write_text(json.dumps({"command": "python -m testbed.sweep --preset benign --detector ad2", "wall_seconds": 600.0}) + "\n")
    return src


def test_the_results_page_has_the_section_only_once_the_study_is_published(tmp_path):
    results = tmp_path / "results"
    results.mkdir()
    assert HEADING not in render(results)[0] and "benign" not in render(results)[0]
    runs = [run(lighting=light, seed=s, ds=100.0 - 10 * s, onsets=[200] if light == "dusk" else []) for light in ("noon", "dusk") for s in (0, 1)]
    publish(sweep_folder(tmp_path, runs), results / "benign", planned=144)
    assert {"benign.md", "benign.csv"} <= {p.name for p in (results / "benign").iterdir()} and not (results / "benign" / "leaderboard.md").exists()
    text, figures = render(results)
    section = text[text.index(HEADING) :].split("\n## ")[0]
    assert section.startswith(f"{HEADING} (partial: 4 of 144 runs)\n") and "`python -m testbed.sweep --preset benign --detector ad2`" in section
    assert "[benign.csv](../results/benign/benign.csv)" in section and "![DS per agent and lighting](figures/benign_ds.png)" in section
    assert "2 of 5 frames at attack probability >= 0.999" in section
    assert "| fuser | ad2 | town1 | dusk | 2 | 95.00 [90.00, 100.00] (n=2) | 0.00 [0.00, 0.00] (n=2) |" in section
    assert text.index("## Clean driving: the leaderboard") < text.index(HEADING) < text.index("## Detection offline")
    figures["benign_ds.png"](tmp_path / "benign_ds.png")
    assert (tmp_path / "benign_ds.png").read_bytes()[:4] == b"\x89PNG"


def test_the_figure_draws_every_agent_and_town_group_with_gaps(tmp_path):
    runs = [
        run(agent=a, route=rt, lighting=light, seed=s, ds=100.0 - 20 * s - (30 if light == "dusk" else 0))
        for a in ("expert", "fuser")
        for rt in ("town1/route0", "seed1000/route0")
        for light in ("noon", "morning", "dusk")
        for s in (0, 1, 2)
    ]
    benign_figure(runs, tmp_path / "benign_ds.png")
    assert (tmp_path / "benign_ds.png").stat().st_size > 10_000


def test_the_watch_key_is_the_rule_false_alarms_applies_to_the_trace():
    """The same frames, the same rule: NaN (never seen) is not suspect, onsets are frames, km zero gives null."""
    from detectors.false_alarms import run_false_alarms
    from gate.rule import GATE_RULE
    from sim.runner import watch_summary

    p = np.zeros(60)
    p[[10, 12, 30, 31, 32, 50]] = 0.9995  # two onsets (frames 13 and 32 of the trace); 50 alone is no alarm
    p[-1] = np.nan
    frames = np.arange(1, 61)
    w = watch_summary(p, frames, driven_m=500.0, rule=GATE_RULE)
    result = {"route": "town1/smoke", "seed": 0, "route_completion": 50.0, "route_length_m": 1000.0}
    assert w == {"rule": {"threshold": GATE_RULE.threshold, "confirm": GATE_RULE.confirm, "window": GATE_RULE.window}, "onsets": [13, 32], "onsets_per_km": 4.0}
    assert run_false_alarms(result, p)["onsets"] == len(w["onsets"])
    assert watch_summary(p, frames, driven_m=0.0, rule=GATE_RULE)["onsets_per_km"] is None


@pytest.mark.slow
def test_a_watched_drive_records_the_gates_onsets_that_its_trace_gives(tmp_path):
    """The expert on town1/smoke, watched by a stub that flags frames 100-139: result.json's `watch` has the onset
    detectors.false_alarms counts on the run's own trace.npz, and the figures a run already wrote are all there."""
    from detectors.false_alarms import read_run, run_false_alarms
    from gate.rule import GATE_RULE
    from sim.alarms import onset_rows
    from sim.runner import run_route
    from testbed.route import write_run
    from testbed.runspec import RunSpec

    spec = RunSpec(agent="expert", route="town1/smoke", traffic="none", width=64, height=48, blank_cameras=True, detector="tests/detectors/stub.py:LateAlarm")
    route = spec.routes()[0]
    log = run_route(
        spec.make_agent(), route, 0, config=spec.sim_config(), progress=False, detector=spec.make_detector(), watch_rule=GATE_RULE, spec=spec.record(route.name)
    )
    write_run(tmp_path, log)
    watched = read_run(tmp_path)
    r = watched.result
    with np.load(tmp_path / "trace.npz") as z:
        frames = z["frame"]
    assert r["watch"]["onsets"] == [101] == frames[onset_rows(GATE_RULE.alarmed(watched.attack_p))].tolist()
    assert run_false_alarms(r, watched.attack_p)["onsets"] == len(r["watch"]["onsets"])
    km = r["route_completion"] / 100.0 * r["route_length_m"] / 1000.0
    assert r["watch"]["onsets_per_km"] == round(1 / km, 3) and r["watch"]["rule"] == GATE_RULE.record()
    assert {"alarms", "detection_delay", "false_alarms_per_km", "fallback_frames"} <= set(r) and r["fallback"] == "none"


def test_the_benign_sweep_writes_its_tables_and_figure(tmp_path, capsys):
    """`--preset benign` over finished runs (none is driven again) writes benign.md / .csv and benign_ds.png, and no
    leaderboard that would pool the lights."""
    from testbed import sweep
    from testbed.runspec import RunSpec

    stub, routes = "tests/detectors/stub.py:LateAlarm", ("town1/smoke", "seed1000/route0")
    for route in routes:
        for light in ("noon", "morning", "overcast", "dusk"):
            spec = RunSpec(agent="expert", route=route, lighting=light, detector=stub)
            folder = sweep.run_folder(tmp_path, spec, agent_name="expert", per_route=True)
            folder.mkdir(parents=True)
            r = {**run(agent="expert", route=route, lighting=light, onsets=[]), "sim_seconds": 10.0}
            (folder / "result.json").write_text(json.dumps(r))
    args = ["--preset", "benign", "--agents", "expert", "--routes", ",".join(routes), "--seeds", "0", "--detector", stub, "--out", str(tmp_path)]
    assert sweep.main(args) == 0
    out = capsys.readouterr().out
    assert "8 of 8 runs already finished" in out and f"wrote {tmp_path / 'benign.md'}" in out
    assert (tmp_path / "benign.csv").read_text().count("\n") == 9 and (tmp_path / "benign_ds.png").stat().st_size > 10_000
    assert not (tmp_path / "leaderboard.md").exists()
