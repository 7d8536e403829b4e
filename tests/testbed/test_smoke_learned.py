"""The learned agents on town1/smoke in dense traffic: they finish it, and their results are the committed bits."""

import pytest

from testbed.runner import run_route, without_wall_clock
from worlds.routes import load_route


@pytest.fixture(scope="module")
def learned_runs():
    """The two learned agents on town1/smoke, seed 0: one drive each, shared by the tests below."""
    from agents.registry import load_agent

    return {name: run_route(load_agent(name), load_route("town1/smoke"), seed=0, progress=False).result for name in ("fuser", "safety")}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fuser", "safety"])
def test_learned_agent_completes_smoke(name, learned_runs):
    """The shipped weights drive town1/smoke, in a town never seen in training, to the end."""
    r = learned_runs[name]
    assert r["route_completion"] == 100.0, (r["status"], r["route_completion"], r["infractions"])
    assert r["status"] == "completed"


@pytest.mark.slow
@pytest.mark.golden
@pytest.mark.parametrize("name", ["fuser", "safety"])
def test_golden_result(name, learned_runs, golden):
    """The run's result.json (minus wall-clock keys) hashes to the committed digest, on any x86-64 machine set up
    with the README's command."""
    r = learned_runs[name]
    golden(name, f"on town1/smoke seed 0: frames {r['frames']}, DS {r['driving_score']}, sim {r['sim_seconds']} s", without_wall_clock(r))
