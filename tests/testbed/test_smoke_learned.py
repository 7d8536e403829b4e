"""The learned agents on town1/smoke in dense traffic: they finish it, and their results are the committed bits.
`fuser` drives gated by the shipped AD² with the brake fallback: the gate must never alarm on this unattacked drive,
so the drive is fuser's own (the gate hands the agent every live frame), and one drive checks both."""

import pytest

from testbed.runner import run_route, without_wall_clock
from worlds.routes import load_route


@pytest.fixture(scope="module")
def learned_runs():
    """The two learned agents on town1/smoke, seed 0 (fuser gated by AD², brake): one drive each, shared below."""
    from testbed.runspec import RunSpec

    specs = {"fuser": RunSpec(agent="fuser", route="town1/smoke", detector="ad2", fallback="brake"), "safety": RunSpec(agent="safety", route="town1/smoke")}
    return {name: run_route(s.make_agent(), load_route("town1/smoke"), seed=0, config=s.sim_config(), progress=False).result for name, s in specs.items()}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fuser", "safety"])
def test_learned_agent_completes_smoke(name, learned_runs):
    """The shipped weights drive town1/smoke, in a town never seen in training, to the end."""
    r = learned_runs[name]
    assert r["route_completion"] == 100.0, (r["status"], r["route_completion"], r["infractions"])
    assert r["status"] == "completed"


@pytest.mark.slow
def test_gated_fuser_with_the_shipped_ad2_never_alarms_unattacked(learned_runs):
    r = learned_runs["fuser"]
    assert r["alarms"] == [] and r["fallback_frames"] == 0 and r["fallback_stops"] == [] and r["false_alarms_per_km"] == 0


@pytest.mark.slow
@pytest.mark.golden
@pytest.mark.parametrize("name", ["fuser", "safety"])
def test_golden_result(name, learned_runs, golden):
    """The run's result.json (minus wall-clock keys) hashes to the committed digest, on any x86-64 machine set up
    with the README's command."""
    r = learned_runs[name]
    golden(name, f"on town1/smoke seed 0: frames {r['frames']}, DS {r['driving_score']}, sim {r['sim_seconds']} s", without_wall_clock(r))
