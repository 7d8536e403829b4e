"""`fuser` on town1/smoke in dense traffic, gated by the shipped AD² with the brake fallback: it finishes, the gate
never alarms on this unattacked drive (so the drive is fuser's own: the gate hands the agent every live frame), and
its result is the committed bits. (`safety`'s drive has its own file, so the two drives can run side by side.)"""

import pytest

from sim.runner import run_route, without_wall_clock
from worlds.routes import load_route


@pytest.fixture(scope="module")
def fuser_run():
    """fuser on town1/smoke, seed 0, gated by AD² with the brake fallback: one drive, shared below."""
    from testbed.runspec import RunSpec

    spec = RunSpec(agent="fuser", route="town1/smoke", detector="ad2", fallback="brake")
    return run_route(spec.make_agent(), load_route("town1/smoke"), seed=0, config=spec.sim_config(), progress=False).result


@pytest.mark.slow
def test_fuser_completes_smoke(fuser_run):
    """The shipped weights drive town1/smoke, in a town never seen in training, to the end."""
    assert fuser_run["route_completion"] == 100.0, (fuser_run["status"], fuser_run["route_completion"], fuser_run["infractions"])
    assert fuser_run["status"] == "completed"


@pytest.mark.slow
def test_gated_fuser_with_the_shipped_ad2_never_alarms_unattacked(fuser_run):
    r = fuser_run
    assert r["alarms"] == [] and r["fallback_frames"] == 0 and r["fallback_stops"] == [] and r["false_alarms_per_km"] == 0


@pytest.mark.slow
@pytest.mark.golden
def test_golden_result(fuser_run, golden):
    """The run's result.json (minus wall-clock keys) hashes to the committed digest, on any x86-64 machine set up
    with the README's command."""
    r = fuser_run
    golden("fuser", f"on town1/smoke seed 0: frames {r['frames']}, DS {r['driving_score']}, sim {r['sim_seconds']} s", without_wall_clock(r))
