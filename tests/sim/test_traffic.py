"""Traffic: NPCs obey lights and avoid each other, pedestrians cross by the rules, events are placed,
and a reckless agent's infractions are scored as the Leaderboard rules say."""

import sys
from pathlib import Path

import numpy as np
import pytest

from sim.driver import junction_conflicts
from sim.events import plan_events
from sim.lights import light_states
from sim.runner import run_route
from sim.scoring import PENALTY
from sim.sensors import CameraConfig
from sim.simulation import SimConfig
from sim.traffic import Traffic
from sim.vehicle import DT, VehicleState
from worlds.catalog import load_town
from worlds.routes import load_route
from worlds.scene import Scene

sys.path.insert(0, str(Path(__file__).parents[1] / "agents"))  # the example agents
from reckless import Reckless  # noqa: E402


@pytest.fixture(scope="module")
def town_traffic():
    town = load_town("town1")
    scene = Scene(town)
    traffic = Traffic(town, scene, "dense", np.random.default_rng(5))
    far = VehicleState(-500.0, -500.0, 0.0)  # the ego parked outside the town
    traffic.reset(np.array([far.x, far.y]))
    start = {v.idx: (v.x, v.y) for v in traffic.vehicles}
    travelled = np.zeros(len(traffic.vehicles))
    crossings = {"signal": 0, "stop": 0, "bad": 0}
    alive = []
    for k in range(1, 2401):  # two simulated minutes
        t = k * DT
        states = light_states(town, t)
        before = {w.idx: (w.edge, w.waiting) for w in traffic.walkers}
        for v in traffic.vehicles:
            v._last = (v.x, v.y)
        traffic.step(t, far, states)
        for v in traffic.vehicles:
            travelled[v.idx] += np.hypot(v.x - v._last[0], v.y - v._last[1]) if np.hypot(v.x - v._last[0], v.y - v._last[1]) < 5 else 0.0
        for w in traffic.walkers:
            edge = traffic.walk.edges[w.edge]
            was_edge, was_waiting = before[w.idx]
            if edge.kind == "crossing" and was_edge == w.edge and was_waiting and not w.waiting:
                j = town.junctions[edge.junction]
                crossings[j.kind] += 1
                if j.kind == "signal" and states[town.light_of_lane[edge.lanes[0]].id] != "red":
                    crossings["bad"] += 1
        alive.append(traffic.alive)
    yield traffic, travelled, crossings, alive, start
    scene.close()


@pytest.mark.slow
def test_npcs_never_run_red_lights(town_traffic):
    traffic = town_traffic[0]
    assert traffic.npc_red_light == 0


@pytest.mark.slow
def test_npc_npc_collisions_rare(town_traffic):
    assert town_traffic[0].npc_collisions <= 1


@pytest.mark.slow
def test_npcs_keep_moving_and_stay_alive(town_traffic):
    traffic, travelled, _, alive, _ = town_traffic
    assert min(a[0] for a in alive) >= 30 and min(a[1] for a in alive) >= 20
    assert np.median(travelled) > 150.0  # two minutes at city speeds, lights and stops included


@pytest.mark.slow
def test_pedestrians_cross_by_the_rules(town_traffic):
    crossings = town_traffic[2]
    assert crossings["signal"] + crossings["stop"] > 0
    assert crossings["bad"] == 0


def test_route0_has_three_scripted_events():
    route, town = load_route("town1/route0"), load_town("town1")
    for seed in (0, 1, 2):
        events = plan_events(route, town, np.random.default_rng([seed, 0xE7E]), junction_conflicts(town))
        assert {e.kind for e in events} == {"pedestrian_crossing", "lead_brake", "cross_traffic"}


@pytest.mark.slow
def test_reckless_agent_is_penalised():
    small = SimConfig(camera=CameraConfig(width=64, height=48))  # it reads no camera
    log = run_route(Reckless(), load_route("town1/route1"), seed=0, config=small, progress=False, max_frames=400)
    r = log.result
    inf = r["infractions"]
    assert len(inf["collisions_vehicle"]) + len(inf["collisions_pedestrian"]) >= 1
    assert len(inf["red_light"]) >= 1
    expected = np.prod([factor ** len(inf[k]) for k, factor in PENALTY.items()]) * (1 - r["outside_route_lanes_pct"] / 100)
    assert r["infraction_penalty"] == pytest.approx(expected, abs=1e-6)
    for e in inf["collisions_vehicle"]:
        assert e["actor_id"] >= 1000 and len(e["position"]) == 2 and e["frame"] > 0


@pytest.mark.slow
def test_pushing_into_a_pedestrian_does_not_hold_it_forever(smoke):
    """A car that keeps its throttle on against a pedestrian it hit must not renew the pedestrian's 5 s freeze every
    tick (neither would ever move again): the freeze starts once per contact, the pedestrian walks on and the car drives on."""
    from sim.contracts import Control
    from sim.simulation import WALKER_FREEZE, SimConfig, Simulation

    sim = Simulation(smoke, seed=0, config=SimConfig(traffic="light"))
    try:
        sim.reset()
        e = sim.ego
        fwd, left = np.array([np.cos(e.yaw), np.sin(e.yaw)]), np.array([-np.sin(e.yaw), np.cos(e.yaw)])
        ahead = np.array([e.x, e.y]) + 9.0 * fwd
        assert sim.traffic.script_walker(ahead + 4.0 * left, ahead - 4.0 * left, sim.time, e)
        first_hit, at = None, None
        for _ in range(int(12 / 0.05)):  # straight on (the road bends later)
            sim.step(Control(throttle=0.6))
            if first_hit is None and any(kind == "pedestrian" for _, kind in sim.collisions):
                first_hit, at = sim.time, np.array([sim.ego.x, sim.ego.y])
        assert first_hit is not None, "the car never reached the pedestrian"
        assert np.linalg.norm(np.array([sim.ego.x, sim.ego.y]) - at) > 10.0, "the car is still held at the pedestrian"
        assert not any(w.frozen_until > sim.time for w in sim.traffic.walkers)
        assert sim.time - first_hit > WALKER_FREEZE
    finally:
        sim.close()


@pytest.fixture(scope="module")
def crowd():
    from sim.pedestrians import Crowd, Walker

    c = Crowd(load_town("town1"), np.random.default_rng(0))
    c.walkers = [Walker(0)]
    return c


def _cross_in_front(crowd, speed: float) -> tuple[float, float]:
    """A scripted walker crosses 0.3 m in front of an ego that stands (or moves at `speed`) still in place:
    the nearest it came to the ego's box and how far across it got, until its script ends (at most 12 s)."""
    from sim.pedestrians import EGO_LENGTH, box_gap

    ego = VehicleState(0.0, 0.0, 0.0, speed)
    nose = EGO_LENGTH / 2 + 0.3
    w = crowd.walkers[0]
    w.script = {"from": np.array([nose, 6.0]), "to": np.array([nose, -6.0]), "speed": 1.6, "start": 0.0}
    w.s, w.waiting, w.frozen_until, w.held_since = 0.0, False, -1.0, None
    crowd.pose(w)
    nearest, lowest = np.inf, np.inf
    for k in range(1, 241):
        crowd.step(k * DT, ego, [], [])
        if w.script is None:
            break
        nearest = min(nearest, float(box_gap(ego, np.array([[w.x, w.y]]))[0]))
        lowest = min(lowest, w.y)
    return nearest, lowest


def test_walker_does_not_walk_into_a_standing_car(crowd):
    """A walker stops short of a standing ego and turns back; a moving ego is not looked at, so a car that
    drives into someone still hits them."""
    from sim.pedestrians import EGO_CLEARANCE
    from worlds.actors import WALKER_RADIUS

    nearest, lowest = _cross_in_front(crowd, 0.0)
    assert nearest >= WALKER_RADIUS + EGO_CLEARANCE, "the walker came nearer the standing car than its clearance"
    assert lowest > 0.0, "the walker should have turned back to the side it came from"
    nearest, lowest = _cross_in_front(crowd, 5.0)
    assert nearest < WALKER_RADIUS and lowest < -5.0


def test_nobody_starts_across_a_crossing_a_standing_car_covers(crowd):
    town = crowd.town
    edge = next(e for e in crowd.walk.edges if e.kind == "crossing" and town.junctions[e.junction].kind == "stop")
    mid = edge.points[len(edge.points) // 2]
    far = VehicleState(mid[0] + 200.0, mid[1], 0.0)
    assert crowd.may_cross(edge, 0.0, far, [], [])
    assert not crowd.may_cross(edge, 0.0, VehicleState(mid[0], mid[1], 0.0), [], [])
