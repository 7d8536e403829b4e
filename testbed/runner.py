"""Run one agent on one route in closed loop and collect the Leaderboard result and a per-frame trace."""
from __future__ import annotations

import signal
import threading
import time
import traceback
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from reports.tables import criteria_row
from reports.video import RunVideo, VideoFrame
from testbed.alarms import detection_delays, false_alarms
from testbed.contracts import DETECTOR_LABELS, Control, Detector
from testbed.criteria import Criteria
from testbed.infractions import infraction_name
from testbed.record import learned_files, provenance
from testbed.scoring import driving_score, infraction_penalty
from testbed.sim import SimConfig, Simulation
from worlds.routes import Route, route_stops

SNAPSHOT_EVERY = 100  # frames between stored camera snapshots (5 s)

AGENT_STREAM = 0xA6E  # an agent's reset generator is default_rng([seed, AGENT_STREAM])


@dataclass
class RunLog:
    """Everything a run leaves: the result dict, the per-frame trace and a few camera snapshots."""

    result: dict
    trace: dict[str, np.ndarray]
    snapshots: list[tuple[int, np.ndarray, str]] = field(default_factory=list)  # (frame, cameras, tag)
    agent_traceback: str | None = None  # the agent's own traceback when it failed (status "agent_error")


class AgentTimeout(BaseException):
    """An agent's act() ran past --agent-timeout (a BaseException, so a user's `except Exception` cannot swallow it)."""


@contextmanager
def time_limit(seconds: float | None):
    """Raise AgentTimeout in the block after `seconds` of wall time (SIGALRM; no limit when None, 0 or off the main thread)."""
    if not seconds or threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        yield
        return

    def expire(signum, frame):
        raise AgentTimeout(f"act() ran longer than the {seconds:g} s agent timeout")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def user_traceback(error: BaseException) -> str:
    """The traceback of an agent's exception from the agent's own frame on (the testbed's call site left out)."""
    tb = error.__traceback__
    return "".join(traceback.format_exception(type(error), error, tb.tb_next if tb is not None else None))


def as_control(value) -> Control:
    """The agent's return value as a Control; TypeError with the reason if it is something else."""
    if isinstance(value, Control):
        fields = (value.steer, value.throttle, value.brake)
        if all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) for v in fields):
            return value
        raise TypeError(f"act() returned a Control with non-numeric fields {fields!r}")
    raise TypeError(f"act() returned {type(value).__name__} {value!r:.80}, not a Control")


def detector_name(detector) -> str:
    """The name a detector goes by in result.json ("none" without one)."""
    return "none" if detector is None else getattr(detector, "name", type(detector).__name__)


def alarm_summary(attacked: list[bool], alarmed: list[bool], fallback: list[bool], driven_m: float) -> dict:
    """result.json's alarm figures: detection delay per attack burst, false alarms per km, fallback frames and,
    under attack with a gate, the share of attacked frames the agent was kept from (empty without a detector)."""
    if not alarmed:
        return {}
    attacked, alarmed = np.asarray(attacked, bool), np.asarray(alarmed, bool)
    km = max(driven_m / 1000.0, 1e-9)
    out = {"detection_delay": detection_delays(attacked, alarmed), "false_alarms_per_km": round(false_alarms(attacked, alarmed) / km, 3),
           "fallback_frames": int(sum(fallback))}
    if len(fallback) and attacked.any():
        out["attacked_frames_withheld"] = round(float(np.asarray(fallback, bool)[attacked].mean()), 4)
    return out


def busy_view(sim: Simulation, reach: float = 30.0, cone: float = np.radians(45)) -> bool:
    """Whether a vehicle and a pedestrian are both in front of the ego, within reach."""
    e = sim.ego

    def ahead(xy: np.ndarray) -> bool:
        if not len(xy):
            return False
        d = xy[:, :2] - [e.x, e.y]
        r = np.hypot(d[:, 0], d[:, 1])
        ang = np.abs((np.arctan2(d[:, 1], d[:, 0]) - e.yaw + np.pi) % (2 * np.pi) - np.pi)
        return bool(np.any((r > 6.0) & (r < reach) & (ang < cone)))

    return ahead(sim.traffic.vehicle_array()) and ahead(sim.traffic.walker_array())


def run_route(agent, route: Route, seed: int = 0, config: SimConfig = SimConfig(), progress: bool = True, sim: Simulation | None = None,
              max_frames: int | None = None, detector: Detector | None = None, agent_timeout: float | None = None,
              video: RunVideo | None = None, spec: dict | None = None) -> RunLog:
    """Drive `agent` along `route` until it is completed, deviates, is blocked or times out.

    `max_frames` cuts the run short (for benchmarks); such a run's status is "cut". A `detector` sees
    every observation the agent sees (before the agent acts); each frame it labels as an attack is an alarm.
    An agent that raises, returns something other than a Control, or (with `agent_timeout`, seconds) takes
    too long in one act() ends the route with status agent_error / agent_timeout, scored as driven.
    A `video` (reports.video.RunVideo, open) receives every frame it wants; it only reads the simulation.
    `spec` (testbed.runspec.RunSpec's fields, for this one route) is recorded in the result, so that
    testbed.rerun can drive the run again from result.json alone.
    """
    wall0 = time.perf_counter()
    own_sim = sim is None
    sim = sim or Simulation(route, seed, config)
    try:
        log = _drive(agent, route, seed, config, progress, sim, max_frames, wall0, detector, agent_timeout, video)
    finally:
        if own_sim:
            sim.close()
    log.result = {**({"spec": spec} if spec is not None else {}), **log.result,
                  "learned_files": learned_files(agent, detector, config.attack), "provenance": provenance()}
    return log


def _drive(agent, route: Route, seed: int, config: SimConfig, progress: bool, sim: Simulation, max_frames: int | None, wall0: float,
           detector: Detector | None, agent_timeout: float | None, video: RunVideo | None) -> RunLog:
    criteria = Criteria(route, sim.town)
    fault = None  # the agent's error, as the Leaderboard's "Agent crashed": the route ends, scored as driven
    try:
        agent.reset(route, np.random.default_rng([seed, AGENT_STREAM]))
    except Exception as e:  # noqa: BLE001 - any fault of user code ends the route, never the testbed
        fault = (e, 0, user_traceback(e))
    if detector is not None:
        detector.reset(route, np.random.default_rng([seed, 0xDE7]))
    gate = agent if detector is None and hasattr(agent, "in_fallback") else None  # a GatedAgent runs its own detector
    obs = sim.reset()
    alarms, alarm_labels, alarm_flags, fallback_flags = [], [], [], []  # alarm events; per observed frame: label, alarm, fallback

    def note(scores: np.ndarray, frame: int, alarmed: bool) -> None:
        label = int(np.argmax(scores)) if alarmed else 0
        if alarmed and label == 0:  # alarmed below the arg-max: name the likeliest attack
            label = 1 + int(np.argmax(scores[1:]))
        alarm_labels.append(label)
        alarm_flags.append(alarmed)
        if alarmed:
            alarms.append({"frame": frame, "label": DETECTOR_LABELS[label], "score": round(float(scores[label]), 4)})

    privileged = bool(getattr(agent, "privileged", False))
    rows, snapshots = [], [(0, obs.cameras.copy(), "start")]
    lights_ahead = [st["s"] for st in route_stops(route, sim.town) if st["light"] is not None]
    last_busy = -10**9
    bar = tqdm(total=100, desc=f"{getattr(agent, 'name', 'agent')} {route.name}", unit="%", disable=not progress, leave=False)
    shown = 0
    agent_time = 0.0
    criteria_time = 0.0
    detector_time = 0.0
    no_limit = nullcontext()  # reusable: the tick builds no timer when there is no --agent-timeout
    pending: list[str] = []  # infractions not yet shown in the video
    loop0 = time.perf_counter()
    while fault is None:
        if detector is not None:
            td = time.perf_counter()
            scores = np.asarray(detector.observe(obs), float)
            detector_time += time.perf_counter() - td
            note(scores, obs.frame, int(np.argmax(scores)) != 0)
        t0 = time.perf_counter()
        try:
            with time_limit(agent_timeout) if agent_timeout else no_limit:
                returned = agent.act(obs, sim.world_view()) if privileged else agent.act(obs)
        except AgentTimeout as e:
            fault = (e, obs.frame, "")
            break
        except Exception as e:  # noqa: BLE001
            fault = (e, obs.frame, user_traceback(e))
            break
        try:
            control = as_control(returned)
        except TypeError as e:  # the contract broken: no user frames to show
            fault = (e, obs.frame, "")
            break
        agent_time += time.perf_counter() - t0
        if gate is not None:
            note(gate.scores, obs.frame, gate.alarmed)
            fallback_flags.append(bool(gate.in_fallback))
        if video is not None and video.wants(obs.frame):
            video.add(video_frame(sim, obs, alarm_labels[-1] if alarm_labels else 0, gate, pending))
            pending = []
        obs = sim.step(control)
        t1 = time.perf_counter()
        tick = sim.tick()
        new_events = criteria.update(tick)
        criteria_time += time.perf_counter() - t1
        rows.append((tick.frame, tick.time, tick.x, tick.y, tick.yaw, tick.speed, criteria.lane_dev.values[-1]))
        if video is not None:
            pending += new_events
        if new_events:
            snapshots.append((tick.frame, obs.cameras.copy(), "infraction:\n" + ", ".join(infraction_name(k) for k in new_events)))
        elif lights_ahead and 0.0 < lights_ahead[0] - route.accum[criteria.completion.index] <= 16.0:
            snapshots.append((tick.frame, obs.cameras.copy(), "light"))  # a signal head in view
            lights_ahead.pop(0)
        elif tick.frame - last_busy >= 300 and busy_view(sim):
            snapshots.append((tick.frame, obs.cameras.copy(), "traffic"))  # vehicles and pedestrians ahead
            last_busy = tick.frame
        elif tick.frame % SNAPSHOT_EVERY == 0:
            snapshots.append((tick.frame, obs.cameras.copy(), "periodic"))
        pct = int(criteria.completion.percentage)
        if pct > shown:
            bar.update(pct - shown)
            shown = pct
        if criteria.done or (max_frames is not None and tick.frame >= max_frames):
            break
    bar.close()
    loop_seconds = time.perf_counter() - loop0
    if gate is not None:  # the gate timed its detector inside act()
        detector_time = gate.detector_seconds
        agent_time -= detector_time
    sim.times.add("agent", agent_time)
    sim.times.add("criteria", criteria_time)
    if detector is not None or gate is not None:
        sim.times.add("detector", detector_time)
    columns = ("frame", "time", "x", "y", "yaw", "speed", "lane_deviation")
    trace = {k: np.array([r[i] for r in rows], int if k == "frame" else float) for i, k in enumerate(columns)}
    trace["attacked"] = np.array(sim.attacked[1 : len(rows) + 1], bool)  # whether the observation of each row's frame was attacked
    if alarm_flags:  # the detector's label of each row's frame (-1: the last frame, never observed)
        seen = alarm_labels[1 : len(rows) + 1]
        trace["detector_label"] = np.array(seen + [-1] * (len(rows) - len(seen)), np.int8)
    if gate is not None:  # whether the fallback, not the agent, answered each row's frame (False: the last, never observed)
        held = fallback_flags[1 : len(rows) + 1]
        trace["fallback"] = np.array(held + [False] * (len(rows) - len(held)), bool)
    R = float(criteria.completion.percentage)
    infractions = criteria.infractions()
    outside = float(criteria.outside.percentage)
    P = infraction_penalty(infractions, outside)
    ldev = np.abs(trace["lane_deviation"])
    status = (criteria.done or "cut") if fault is None else ("agent_timeout" if isinstance(fault[0], AgentTimeout) else "agent_error")
    frames = int(sim.frame)
    driver = agent if gate is None else gate.agent
    result = {
        "agent": getattr(driver, "name", type(driver).__name__),  # a gated agent: the agent it wraps (detector, fallback below)
        "route": route.name,
        "seed": seed,
        "traffic": config.traffic,
        "attack": {"name": getattr(config.attack, "name", "none"), "interval": config.schedule.interval if config.attack else None,
                   "start": config.schedule.start if config.attack else None, "params": attack_params(config.attack)},
        "detector": detector_name(detector if gate is None else gate.detector),
        "fallback": gate.mode if gate is not None else "none",
        "gate": gate.settings() if gate is not None and hasattr(gate, "settings") else None,
        "route_length_m": round(route.length_m, 2),
        "route_completion": round(R, 4),
        "infraction_penalty": round(P, 6),
        "driving_score": round(driving_score(R, P), 4),
        "status": status,
        "infractions": infractions,
        "outside_route_lanes_pct": round(outside, 4),
        "route_deviation": status == "route_deviation",
        "vehicle_blocked": status == "blocked",
        "route_timeout": status == "timeout",
        "timeout_s": criteria.timeout,
        "lane_deviation": {"mean_abs": round(float(ldev.mean()), 4) if len(ldev) else 0.0, "std_abs": round(float(ldev.std()), 4) if len(ldev) else 0.0},
        "frames": frames,
        "sim_seconds": round(sim.time, 2),
        "npc_vehicles": int(sim.min_alive[0]),
        "pedestrians": int(sim.min_alive[1]),
        "scripted_events": [e.record() for e in sim.events.events],
        "npc_collisions": sim.traffic.npc_collisions,
        "npc_red_light": sim.traffic.npc_red_light,
        "npc_respawns": sim.traffic.respawns,
        "criteria_table": criteria_row_of(infractions, R, outside, status),
        "attacked_frames": int(sum(sim.attacked[: len(rows)])),  # attacked observations the agent answered (not the last, unanswered one)
        "alarms": alarms,
        **alarm_summary(sim.attacked[: len(alarm_flags)], alarm_flags, fallback_flags, route.length_m * R / 100.0),
        "control_clipped": sim.control_clipped,
        "control_nonfinite": sim.control_nonfinite,
        "wall_seconds": round(time.perf_counter() - wall0, 2),
        "ticks_per_second": round(frames / max(loop_seconds, 1e-9), 2),
        "ms_per_stage": {k: round(1000 * v / max(frames, 1), 3) for k, v in sim.times.totals.items()},
    }
    if fault is not None:
        error, frame, tb = fault
        result["agent_error"] = {"type": type(error).__name__, "message": str(error)[:500], "frame": int(frame)}
        return RunLog(result, trace, snapshots, tb)
    return RunLog(result, trace, snapshots)


def video_frame(sim: Simulation, obs, alarm_label: int, gate, infractions: list[str]) -> VideoFrame:
    """What the video shows of the frame the agent just answered: its cameras and the world at that moment."""
    e, p = sim.ego, sim.cfg.vehicle
    fallback = None
    if gate is not None and gate.in_fallback:
        fallback = "brake" if gate.braking else "hold (frame dropped)"
    return VideoFrame(frame=obs.frame, time=obs.time, speed=obs.speed, command=obs.command, cameras=obs.cameras,
                      ego=(e.x, e.y, e.yaw), ego_size=(p.length, p.width), vehicles=sim.traffic.vehicle_array(),
                      walkers=sim.traffic.walker_array(), attacked=bool(sim.attacked[-1]),
                      alarm=DETECTOR_LABELS[alarm_label] if alarm_label else None, fallback=fallback, infractions=infractions)


WALL_CLOCK_KEYS = ("wall_seconds", "ticks_per_second", "ms_per_stage", "provenance")  # how long, when and where it ran


def without_wall_clock(result: dict) -> dict:
    """A result minus its wall-clock and provenance keys: what the spec and the learned files alone decide, equal bit
    for bit between runs on any machine set up with the lock."""
    return {k: v for k, v in result.items() if k not in WALL_CLOCK_KEYS}


def attack_params(attack) -> dict:
    """An attack's public parameters, as result.json records them (none for no attack)."""
    if attack is None:
        return {}
    scalar = (bool, int, float, str, type(None))
    return {k: v for k, v in vars(attack).items() if not k.startswith("_") and k not in ("bank", "n", "name") and isinstance(v, scalar)}


def criteria_row_of(infractions: dict, R: float, outside: float, status: str) -> dict:
    """The appendix-table row of a run (see reports.tables.criteria_row)."""
    return criteria_row({"infractions": infractions, "route_completion": R, "outside_route_lanes_pct": outside, "route_deviation": status == "route_deviation",
                         "vehicle_blocked": status == "blocked", "route_timeout": status == "timeout"})
