"""Sweep aggregation: means over seeds with 95 % bootstrap intervals, checked against scipy.stats.bootstrap itself."""

import numpy as np
import pytest
from scipy.stats import bootstrap

from reports.stats import RESAMPLES, SEED, format_ci, mean_ci
from reports.sweep import summary_rows


def test_interval_is_scipys_percentile_bootstrap():
    values = [10.0, 50.0, 90.0, 42.0]
    m, lo, hi, n = mean_ci(values)
    ref = bootstrap(
        (np.array(values),), np.mean, confidence_level=0.95, n_resamples=RESAMPLES, method="percentile", rng=np.random.default_rng(SEED)
    ).confidence_interval
    assert (m, n) == (48.0, 4)
    assert lo == pytest.approx(ref.low) and hi == pytest.approx(ref.high)
    assert 10.0 <= lo < m < hi <= 90.0
    assert mean_ci(values) == (m, lo, hi, n)  # seeded: the same results print the same interval


def test_one_run_or_equal_runs_have_no_spread():
    assert mean_ci([100.0]) == (100.0, 100.0, 100.0, 1)
    assert mean_ci([7.0, 7.0, 7.0]) == (7.0, 7.0, 7.0, 3)
    assert format_ci([100.0]) == "100.00 (n=1)"
    with pytest.raises(ValueError):
        mean_ci([])


def result(agent, attack, seed, ds, r=100.0, p=1.0):
    """A synthetic result.json with the keys the tables read."""
    return {
        "agent": agent,
        "seed": seed,
        "attack": {"name": attack, "interval": None if attack == "none" else 1, "params": {}},
        "driving_score": ds,
        "route_completion": r,
        "infraction_penalty": p,
        "status": "completed",
        "lane_deviation": {"mean_abs": 0.1, "std_abs": 0.05},
    }


def test_summary_rows_print_mean_interval_and_n():
    results = [result("fuser", "none", s, 100.0) for s in range(3)]
    results += [result("fuser", "poltergeist", s, ds, r=ds) for s, ds in enumerate([14.0, 60.0, 100.0])]
    rows = summary_rows(results, "poltergeist")
    assert [row["Attack"] for row in rows] == ["none", "poltergeist"]
    assert rows[0]["DS"] == "100.00 [100.00, 100.00] (n=3)"
    m, lo, hi, n = mean_ci([14.0, 60.0, 100.0])
    assert rows[1]["DS"] == f"{m:.2f} [{lo:.2f}, {hi:.2f}] (n=3)" and rows[1]["runs"] == "3"
    assert rows[1]["P"] == "1.000 [1.000, 1.000] (n=3)"


def test_summary_rows_aggregate_seeds_and_routes():
    """Runs of one configuration on two routes x three seeds are one cell of n = 6, checked against scipy."""
    ds = {
        ("town1/route0", 0): 100.0,
        ("town1/route0", 1): 42.0,
        ("town1/route0", 2): 80.0,
        ("town1/route1", 0): 10.0,
        ("town1/route1", 1): 55.0,
        ("town1/route1", 2): 100.0,
    }
    results = [{**result("safety", "poltergeist", s, v, r=v), "route": route} for (route, s), v in ds.items()]
    row = summary_rows(results, "poltergeist")[0]
    values = np.array(list(ds.values()))
    ref = bootstrap((values,), np.mean, n_resamples=RESAMPLES, method="percentile", rng=np.random.default_rng(SEED)).confidence_interval
    assert row["DS"] == f"{values.mean():.2f} [{ref.low:.2f}, {ref.high:.2f}] (n=6)" and row["runs"] == "6"


def test_leaderboard_rows_by_agent_and_town_group():
    from reports.leaderboard import leaderboard_rows, town_group

    assert (town_group("town1/route3"), town_group("seed1000/route0"), town_group("seed4/route0")) == ("town1", "held-out", "seed4")
    infr = {k: [] for k in ("collisions_pedestrian", "collisions_vehicle", "collisions_layout", "red_light", "stop_sign")}

    def run(agent, route, ds, r, ped=0, status="completed"):
        return {
            "agent": agent,
            "route": route,
            "driving_score": ds,
            "route_completion": r,
            "infraction_penalty": ds / r if r else 1.0,
            "route_length_m": 1000.0,
            "status": status,
            "infractions": {**infr, "collisions_pedestrian": [{}] * ped},
        }

    results = [
        run("fuser", "town1/route0", 100.0, 100.0),
        run("fuser", "town1/route1", 50.0, 100.0, ped=1),
        run("fuser", "seed1000/route0", 20.0, 40.0, status="blocked"),
        run("safety", "town1/route0", 100.0, 100.0),
    ]
    rows = leaderboard_rows(results)
    assert [(r["Agent"], r["Towns"]) for r in rows] == [("fuser", "town1"), ("safety", "town1"), ("fuser", "held-out")]
    assert rows[0]["DS"].startswith("75.00 [") and rows[0]["DS"].endswith("(n=2)") and rows[0]["km"] == "2.0"
    assert rows[0]["pedestrian /km"] == "0.50" and rows[0]["not completed"] == "-"
    assert rows[2]["km"] == "0.4" and rows[2]["not completed"] == "blocked 1"
