"""The detector gate and its fallbacks, with stub detectors and agents (no simulator)."""

import numpy as np
import pytest

from gate.fallback import COMFORT_DECEL, HARD_DECEL, Brake, brake_for
from gate.gate import GatedAgent
from gate.rule import CONFIRM, WINDOW, window_alarms
from sim.contracts import Control, Observation


def obs(frame, speed=8.0, compass=0.0, lidar=None, cameras=None):
    return Observation(
        cameras=np.full((3, 4, 4, 3), frame % 256, np.uint8) if cameras is None else cameras,
        lidar=np.zeros((0, 3), np.float32) if lidar is None else lidar,
        gnss=np.zeros(2),
        compass=compass,
        imu=np.zeros(6),
        speed=speed,
        target_point=np.array([10.0, 0.0]),
        command="follow",
        frame=frame,
        time=frame * 0.05,
    )


class Alarms:
    """Stub detector: attacked (P(benign) = 0.0005) on the frames in `attacked`."""

    name = "stub"

    def __init__(self, attacked):
        self.attacked = set(attacked)

    def reset(self, route, rng):
        pass

    def observe(self, o):
        return np.array([0.0005, 0.0, 0.9995, 0.0]) if o.frame in self.attacked else np.array([0.97, 0.01, 0.01, 0.01])


class Driver:
    """Stub agent: full throttle; records the frames (by their camera value) it was shown."""

    name = "driver"

    def __init__(self):
        self.seen, self.plan = [], np.array([[float(x), 0.0] for x in range(1, 30)])

    def reset(self, route, rng):
        self.seen = []

    def act(self, o):
        self.seen.append(int(o.cameras[0, 0, 0, 0]))
        return Control(throttle=1.0)


def drive(gate, frames):
    gate.reset(None, np.random.default_rng(0))
    out = []
    for f in frames:
        c = gate.act(obs(f))
        out.append((gate.in_fallback, c))
    return out


def test_brake_gate_hands_over_on_the_alarm_and_back_after_release():
    agent = Driver()
    gate = GatedAgent(agent, Alarms(range(10, 15)), "brake", confirm=1, window=1, release=5)  # every suspect frame alarms
    out = drive(gate, range(30))
    fallback = [f for f, _ in out]
    # alarms on frames 10-14; benign again from 15; control returns after 5 benign frames (at 19)
    assert fallback == [False] * 10 + [True] * 9 + [False] * 11
    assert all(c.throttle == 0.0 and c.brake == pytest.approx(brake_for(COMFORT_DECEL)) for f, c in out if f)
    assert agent.seen == list(range(10)) + list(range(19, 30))  # the agent never saw an attacked frame


def test_confirm_in_a_window_as_long_lets_single_suspect_frames_pass_and_alarms_on_the_second_in_a_row():
    agent = Driver()
    gate = GatedAgent(agent, Alarms({5, 9, 10, 11}), "brake", confirm=2, window=2, release=3)
    gate.reset(None, np.random.default_rng(0))
    fallback, alarmed, suspect = [], [], []
    for f in range(20):
        gate.act(obs(f))
        fallback.append(gate.in_fallback)
        alarmed.append(gate.alarmed)
        suspect.append(gate.suspect)
    assert suspect == [f in (5, 9, 10, 11) for f in range(20)]
    assert alarmed == [f in (10, 11) for f in range(20)]  # frame 5 alone, frame 9 the first of a run
    assert fallback == [False] * 10 + [True] * 4 + [False] * 6  # braking 10-13; 12, 13, 14 unsuspected: back at 14
    assert agent.seen == list(range(10)) + list(range(14, 20))


def test_an_alarm_during_release_restarts_the_count():
    gate = GatedAgent(Driver(), Alarms({5, 8}), "brake", confirm=1, window=1, release=4)
    fallback = [f for f, _ in drive(gate, range(20))]
    assert fallback == [False] * 5 + [True] * 7 + [False] * 8  # 8 alarms again; release after 9, 10, 11, 12


def test_hold_drives_on_the_last_clean_frame_for_a_bounded_time_then_brakes():
    agent = Driver()
    gate = GatedAgent(agent, Alarms(range(10, 40)), "hold", release=3, hold_frames=6)
    out = drive(gate, range(50))
    assert agent.seen[:10] == list(range(10))
    assert agent.seen[10:16] == [9] * 6  # six frames driven on frame 9's cameras
    braking = [c for f, c in out[16:42]]
    assert all(c.throttle == 0.0 and c.brake > 0 for c in braking)
    assert agent.seen[16:] == list(range(45, 50))  # 2 of the last 5 suspect until frame 42; 43, 44, 45 without an alarm: back at 45


def test_hold_drops_each_suspect_frame_without_braking():
    agent = Driver()
    gate = GatedAgent(agent, Alarms({4, 8, 12}), "hold")  # d = 4 from frame 4: never two suspect frames in a row
    out = drive(gate, range(16))
    assert [f for f, _ in out] == [f in (4, 8, 12) for f in range(16)]
    assert agent.seen == [0, 1, 2, 3, 3, 5, 6, 7, 7, 9, 10, 11, 11, 13, 14, 15]  # suspect frames replaced by the one before
    assert all(c.throttle == 1.0 for _, c in out) and not gate.alarmed


def test_hold_under_an_attack_from_frame_0_brakes_until_a_clean_frame_then_drops_the_attacked_ones():
    agent = Driver()
    gate = GatedAgent(agent, Alarms(range(0, 20, 4)), "hold", release=3)  # d = 4 from frame 0: no clean frame to hold yet
    out = drive(gate, range(12))
    assert [f for f, _ in out] == [True, True, False, False, True, False, False, False, True, False, False, False]
    assert out[0][1].brake > 0 and out[1][1].brake > 0  # braking until 3 frames without an alarm (frames 0, 1, 2)
    assert agent.seen == [2, 3, 3, 5, 6, 7, 7, 9, 10, 11]


def alarm_frames(gate, suspect_frames, frames=40):
    """The frames on which the gate alarmed, fed a stub detector suspicious on `suspect_frames`."""
    gate.detector = Alarms(suspect_frames)
    gate.reset(None, np.random.default_rng(0))
    out = []
    for f in range(frames):
        gate.act(obs(f))
        out.append(gate.alarmed)
    return out


@pytest.mark.parametrize("d", [1, 2, 3, 4])
def test_the_default_window_alarms_on_periodic_attacks_by_their_second_frame(d):
    """Attacked on every d-th frame from frame 10: "2 in a row" never fires for d > 1; 2 of the last 5 fires on the
    attack's second frame, d frames after it starts, and the pure rule says the same frames."""
    attacked = set(range(10, 40, d))
    alarmed = alarm_frames(GatedAgent(Driver(), Alarms([]), "brake"), attacked)
    assert alarmed.index(True) == 10 + d
    assert alarmed == window_alarms([f in attacked for f in range(40)], CONFIRM, WINDOW).tolist()
    in_a_row = alarm_frames(GatedAgent(Driver(), Alarms([]), "brake", window=CONFIRM), attacked)
    assert any(in_a_row) == (d == 1)


def test_window_rule_on_synthetic_streams():
    """Every d-th frame for d = 1..4 alarms after (confirm - 1) * d frames when the window holds that many; a clean
    stream with isolated suspect frames further apart than the window never alarms."""
    n = 60
    for d in (1, 2, 3, 4):
        stream = np.zeros(n, bool)
        stream[20::d] = True
        for confirm, window in ((2, 4), (2, 5), (3, 9)):
            first = np.flatnonzero(window_alarms(stream, confirm, window))
            fits = (confirm - 1) * d < window
            assert (len(first) and first[0] - 20 == (confirm - 1) * d) if fits else not len(first), (d, confirm, window)
    clean = np.zeros(n, bool)
    clean[[3, 9, 15, 40]] = True  # single false positives, 6 frames apart
    assert not window_alarms(clean, 2, 5).any() and window_alarms(clean, 2, 7).any()
    assert window_alarms(clean, 1, 1).tolist() == clean.tolist()


def test_threshold_is_on_the_attack_probability():
    class Unsure(Alarms):
        def observe(self, o):
            return np.array([0.55, 0.15, 0.15, 0.15])  # argmax benign, attack probability 0.45

    assert not any(f for f, _ in drive(GatedAgent(Driver(), Unsure([]), "brake", threshold=0.5, confirm=1), range(5)))
    assert all(f for f, _ in drive(GatedAgent(Driver(), Unsure([]), "brake", threshold=0.4, confirm=1), range(5)))


def test_bad_gate_settings_are_refused():
    with pytest.raises(ValueError, match="unknown fallback"):
        GatedAgent(Driver(), Alarms([]), "coast")
    with pytest.raises(ValueError):
        GatedAgent(Driver(), Alarms([]), "brake", release=0)
    with pytest.raises(ValueError):
        GatedAgent(Driver(), Alarms([]), "brake", confirm=0)
    with pytest.raises(ValueError):
        GatedAgent(Driver(), Alarms([]), "brake", confirm=3, window=2)


def test_brake_follows_the_plan_by_odometry_and_stops_hard_for_an_obstacle():
    b = Brake()
    arc = np.array([[8 * np.sin(a), 8 * (1 - np.cos(a))] for a in np.linspace(0.05, 1.5, 30)])  # a left turn of radius 8 m
    b.take_over(arc, compass=0.0)
    c = b.act(obs(0, speed=5.0))
    assert c.steer > 0.2 and c.throttle == 0.0 and c.brake == pytest.approx(brake_for(COMFORT_DECEL))
    b.take_over(np.array([[5.0, 0.0], [10.0, 0.0]]), compass=0.0)
    assert b.act(obs(1, speed=5.0, compass=0.3)).steer < -0.1  # turned left of the straight plan: steer back right
    wall = np.array([[6.0, 0.0, 1.0]], np.float32)
    assert b.act(obs(2, speed=5.0, lidar=wall)).brake == pytest.approx(brake_for(HARD_DECEL))
    b.take_over(None, compass=0.0)
    assert b.act(obs(3, speed=5.0)).steer == 0.0  # no plan: wheel straight


class AlarmFrom:
    """Stub detector for closed loop: attacked from frame `start` on."""

    name = "from"

    def __init__(self, start):
        self.start = start

    def reset(self, route, rng):
        pass

    def observe(self, o):
        return np.array([0.0, 0.0, 1.0, 0.0]) if o.frame >= self.start else np.array([1.0, 0.0, 0.0, 0.0])


@pytest.mark.slow
def test_gated_expert_stops_in_lane_in_closed_loop(smoke):
    from agents.expert import Expert
    from sim.runner import run_route
    from sim.sensors import CameraConfig
    from sim.simulation import SimConfig

    small = SimConfig(traffic="none", camera=CameraConfig(width=64, height=48))  # the expert ignores its cameras
    log = run_route(GatedAgent(Expert(), AlarmFrom(200), "brake"), smoke, seed=0, config=small, progress=False, max_frames=400)
    r, t = log.result, log.trace
    assert r["fallback"] == "brake" and r["detector"] == "from" and r["status"] == "cut"
    # suspect from frame 200, alarmed (CONFIRM = 2) and braking from 201
    assert r["fallback_frames"] == 199 and t["fallback"][t["frame"] >= 201][:-1].all() and not t["fallback"][t["frame"] < 201].any()
    assert r["alarms"] == [{"first": 201, "last": 399, "label": "snal", "score": 1.0}]  # one span: alarmed to the end
    assert r["false_alarms_per_km"] > 0 and r["detection_delay"]["bursts"] == 0  # nothing was attacked: the alarm is false
    assert t["speed"][t["frame"] == 200][0] > 3.0 and t["speed"][-1] < 0.05  # it was driving, and it stopped
    assert np.abs(t["lane_deviation"][t["frame"] >= 200]).max() < 0.6  # in its lane
    assert not any(r["infractions"].values())
    assert "detector" in r["ms_per_stage"]


def test_the_gate_alarms_on_a_camera_that_fails_the_challenge_and_shows_the_agent_the_frame_without_the_gain():
    from sim.challenge import ExposureChallenge

    challenge, base = ExposureChallenge(5, 0.04), np.random.default_rng(0).uniform(40, 200, (3, 8, 8, 3)).astype(np.float32)
    live = [np.clip(np.rint(base * np.float32(challenge.gain(t))), 0, 255).astype(np.uint8) for t in range(80)]
    gate = GatedAgent(Driver(), Alarms([]), "brake", challenge=challenge)
    driver = gate.agent
    gate.reset(None, np.random.default_rng(0))
    steps = []
    for t, cams in enumerate(live[:40] + [live[39]] * 40):  # the feed frozen from frame 40
        gate.act(obs(t, cameras=cams))
        steps.append(gate.last_step())
    assert not any(s.alarmed or s.failed_check for s in steps[:40])
    assert any(s.failed_check == "challenge" for s in steps[40:]) and all(s.in_fallback for s in steps[50:])
    assert all(abs(seen - round(float(base[0, 0, 0, 0]))) <= 1 for seen in driver.seen[:40])  # the gain divided out
    assert gate.settings()["challenge"] == 0.04 and "challenge" not in GatedAgent(Driver(), Alarms([]), "brake").settings()


class ContradictsFrom:
    """Stub lidar check: the cameras contradict the lidar from frame `start` on (a feed that is not the world)."""

    confidence, wedges, learned_files = 0.99, 2, {"lidar_check.safetensors": "0" * 64}

    def __init__(self, start):
        self.start, self.frame = start, -1

    def margin(self, cameras, lidar):
        self.frame += 1
        return 2.0 if self.frame >= self.start else 0.0


@pytest.mark.slow
def test_a_frame_the_lidar_contradicts_hands_the_car_to_the_camera_free_driver_whatever_the_mode(smoke):
    """The same drive as the stop in lane above, but the alarm comes from the lidar check: under `brake` the car is not
    stopped, the camera-free driver drives it on, and the alarms name the check."""
    from agents.expert import Expert
    from sim.runner import run_route
    from sim.sensors import CameraConfig
    from sim.simulation import SimConfig

    small = SimConfig(traffic="none", camera=CameraConfig(width=64, height=48))
    gate = GatedAgent(Expert(), AlarmFrom(10**9), "brake", lidar_check=ContradictsFrom(200))
    log = run_route(gate, smoke, seed=0, config=small, progress=False, max_frames=400)
    r, t = log.result, log.trace
    assert r["alarms"] == [{"first": 201, "last": 399, "label": "lidar", "score": 1.0}]
    assert t["fallback"][t["frame"] >= 201][:-1].all() and not t["fallback"][t["frame"] < 201].any()
    assert t["speed"][-1] > 3.0 and not any(r["infractions"].values())  # driven on, not stopped
    assert r["gate"]["lidar_check"] == {"confidence": 0.99, "wedges": 2} and "lidar_check.safetensors" in r["learned_files"]


def test_an_alarm_that_stands_on_a_failed_check_names_it_on_the_frames_between_failures():
    gate = GatedAgent(Driver(), Alarms([]), "brake", lidar_check=ContradictsFrom(10**9))
    gate.reset(None, np.random.default_rng(0))
    steps = []
    for t in range(12):
        gate.lidar_check.start = 0 if t in (4, 5, 8) else 10**9  # the lidar contradicts frames 4, 5 and 8 only
        gate.act(obs(t))
        steps.append(gate.last_step())
    assert [s.failed_check for s in steps[3:10]] == [None, "lidar", "lidar", None, None, "lidar", None]
    assert all(s.alarmed and s.alarm_check == "lidar" for s in steps[5:10])  # frames 6, 7 and 9 alarm on the window's failures
    assert not steps[3].alarmed and steps[3].alarm_check is None
