"""Sweep aggregation: means over seeds with 95 % bootstrap intervals, checked against scipy.stats.bootstrap itself."""
import numpy as np
import pytest
from scipy.stats import bootstrap

from reports.stats import RESAMPLES, SEED, format_ci, mean_ci
from reports.sweep import summary_rows


def test_interval_is_scipys_percentile_bootstrap():
    values = [10.0, 50.0, 90.0, 42.0]
    m, lo, hi, n = mean_ci(values)
    ref = bootstrap((np.array(values),), np.mean, confidence_level=0.95, n_resamples=RESAMPLES, method="percentile",
                    rng=np.random.default_rng(SEED)).confidence_interval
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
    return {"agent": agent, "seed": seed, "attack": {"name": attack, "interval": None if attack == "none" else 1, "params": {}},
            "driving_score": ds, "route_completion": r, "infraction_penalty": p, "status": "completed",
            "lane_deviation": {"mean_abs": 0.1, "std_abs": 0.05}}


def test_summary_rows_print_mean_interval_and_n():
    results = [result("fuser", "none", s, 100.0) for s in range(3)]
    results += [result("fuser", "poltergeist", s, ds, r=ds) for s, ds in enumerate([14.0, 60.0, 100.0])]
    rows = summary_rows(results, "poltergeist")
    assert [row["Attack"] for row in rows] == ["none", "poltergeist"]
    assert rows[0]["DS"] == "100.00 [100.00, 100.00] (n=3)"
    m, lo, hi, n = mean_ci([14.0, 60.0, 100.0])
    assert rows[1]["DS"] == f"{m:.2f} [{lo:.2f}, {hi:.2f}] (n=3)" and rows[1]["runs"] == "3"
    assert rows[1]["P"] == "1.000 [1.000, 1.000] (n=3)"
