"""The gate with the shipped AD² in closed loop: it stops the car under attack (that it never alarms unattacked is
checked on the learned agents' smoke drive, tests/testbed/test_smoke_learned.py)."""

import pytest


def gated_smoke_run(attack: str, max_frames):
    from sim.runner import run_route
    from testbed.runspec import RunSpec
    from worlds.routes import load_route

    spec = RunSpec(agent="fuser", route="town1/smoke", traffic="light", attack=attack, attack_start=150, detector="ad2", fallback="brake")
    return run_route(spec.make_agent(), load_route("town1/smoke"), seed=0, config=spec.sim_config(), progress=False, max_frames=max_frames)


@pytest.mark.slow
@pytest.mark.golden
def test_gated_fuser_with_the_shipped_ad2_stops_under_attack(golden):
    """Attacked (ESIA) from frame 150 on, the shipped AD² alarms within a few frames and the brake fallback
    stops the car without a collision; the run's result and trace are the committed bits (golden.json)."""
    from sim.runner import without_wall_clock

    log = gated_smoke_run("esia", 400)
    r, t = log.result, log.trace
    assert r["detection_delay"]["bursts"] == 1 and r["detection_delay"]["max_frames"] <= 3
    assert r["status"] == "cut" and any(a["first"] in (150, 151, 152, 153) for a in r["alarms"])
    assert not any(r["infractions"][k] for k in ("collisions_pedestrian", "collisions_vehicle", "collisions_layout"))
    assert t["speed"][-1] < 0.05 and t["fallback"][t["frame"] > 160][:-1].all()
    golden("fuser+ad2+brake esia", "gated on town1/smoke seed 0, 400 frames", without_wall_clock(r), *(t[k] for k in sorted(t)))
