"""`safety` on town1/smoke in dense traffic: it finishes, and its result is the committed bits."""

import pytest

from sim.runner import run_route, without_wall_clock
from worlds.routes import load_route


@pytest.fixture(scope="module")
def safety_run():
    """safety on town1/smoke, seed 0: one drive, shared below."""
    from testbed.runspec import RunSpec

    spec = RunSpec(agent="safety", route="town1/smoke")
    return run_route(spec.make_agent(), load_route("town1/smoke"), seed=0, config=spec.sim_config(), progress=False).result


@pytest.mark.slow
def test_safety_completes_smoke(safety_run):
    """The shipped weights drive town1/smoke, in a town never seen in training, to the end."""
    assert safety_run["route_completion"] == 100.0, (safety_run["status"], safety_run["route_completion"], safety_run["infractions"])
    assert safety_run["status"] == "completed"


@pytest.mark.slow
@pytest.mark.golden
def test_golden_result(safety_run, golden):
    """The run's result.json (minus wall-clock keys) hashes to the committed digest, on any x86-64 machine set up
    with the README's command."""
    r = safety_run
    golden("safety", f"on town1/smoke seed 0: frames {r['frames']}, DS {r['driving_score']}, sim {r['sim_seconds']} s", without_wall_clock(r))
