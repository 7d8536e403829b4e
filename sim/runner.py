"""Run one agent on one route in closed loop and collect the Leaderboard result and a per-frame trace."""

from __future__ import annotations

import multiprocessing
import signal
import threading
import time
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from core.infractions import infraction_name
from core.provenance import learned_files, provenance
from reports.tables import criteria_row
from reports.video import RunVideo, VideoFrame
from sim.alarms import alarm_spans, detection_delays, false_alarms, onset_rows
from sim.contracts import DETECTOR_LABELS, Control, Detector, Gate, GateStep, WatchRule
from sim.criteria import Criteria
from sim.faults import Interrupted, PluginFault, call_plugin, checked_scores
from sim.scoring import driving_score, infraction_penalty
from sim.simulation import SimConfig, Simulation
from sim.vehicle import VehicleParams
from worlds.markings import stop_place
from worlds.routes import Route, route_stops
from worlds.scene import texture_cache_digest

CAR = VehicleParams()  # the footprint a fallback's stop is judged by on the map
SNAPSHOT_EVERY = 100  # frames between stored camera snapshots (5 s)

AGENT_STREAM = 0xA6E  # an agent's reset generator is default_rng([seed, AGENT_STREAM])


@dataclass
class RunLog:
    """Everything a run leaves: the result dict, the per-frame trace and a few camera snapshots."""

    result: dict
    trace: dict[str, np.ndarray]
    snapshots: list[tuple[int, np.ndarray, str]] = field(default_factory=list)  # (frame, cameras, tag)
    failed: str | None = None  # the plugin whose fault ended the route: "agent", "attack" or "detector"
    user_traceback: str | None = None  # its own traceback ("" for a broken contract, which has no user frames)
    interrupted_by: int | None = None  # the signal that ended the route as "interrupted" (SIGINT: Ctrl-C, SIGTERM)


class AgentTimeout(BaseException):
    """An agent's act() ran past --agent-timeout (a BaseException, so a user's `except Exception` cannot swallow it)."""


NO_LIMIT = nullcontext()  # reusable: a tick builds no timer when there is no agent timeout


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


def alarm_summary(attacked: list[bool], alarmed: list[bool], *, fallback: list[bool], driven_m: float) -> dict:
    """result.json's alarm figures of a watched run: detection delay per attack burst, false alarms per km, fallback frames
    and, under attack with a gate, the share of attacked frames the agent was kept from."""
    attacked, alarmed = np.asarray(attacked, bool), np.asarray(alarmed, bool)
    km = max(driven_m / 1000.0, 1e-9)
    out = {
        "detection_delay": detection_delays(attacked, alarmed),
        "false_alarms_per_km": round(false_alarms(attacked, alarmed) / km, 3),
        "fallback_frames": int(sum(fallback)),
    }
    if len(fallback) and attacked.any():
        out["attacked_frames_withheld"] = round(float(np.asarray(fallback, bool)[attacked].mean()), 4)
    return out


def watch_summary(attack_p: np.ndarray, frames: np.ndarray, *, driven_m: float, rule: WatchRule) -> dict:
    """result.json's `watch` of a run a detector watched without a gate: the gate's rule applied to the trace's frames
    (as detectors.false_alarms applies it), the frames where its alarms would begin, and those per driven km (null
    when the car drove none), so a published study, which keeps no traces, still has the gate's false alarms."""
    first = np.asarray(frames)[onset_rows(rule.alarmed(attack_p))]
    km = driven_m / 1000.0
    return {"rule": rule.record(), "onsets": [int(f) for f in first], "onsets_per_km": round(len(first) / km, 3) if km > 0 else None}


def perturbation_summary(attacked: list[bool], perturbation: list[float]) -> dict:
    """The attack's perturbation as sent: its mean |attacked - clean| (grey levels) over the attacked frames, and how
    many of them it sent unchanged (an adaptive attack may send a frame clean where the detector would flag it)."""
    hit = np.asarray(attacked, bool)
    p = np.asarray(perturbation, float)[hit]
    return {"mean_abs_perturbation": round(float(p.mean()), 4) if len(p) else 0.0, "sent_unchanged": int((p == 0).sum())}


def unflagged_summary(sim: Simulation, attack_p: list[float], threshold: float) -> dict:
    """The share of attacked frames that carried a perturbation and that the gate's detector did not find suspect."""
    n = min(len(attack_p), len(sim.attacked))
    hit = np.asarray(sim.attacked[:n], bool)
    if not hit.any():
        return {}
    perturbed = np.asarray(sim.perturbation[:n], float) > 0
    unflagged = np.asarray(attack_p[:n], float) < threshold
    return {"attacked_frames_unflagged": round(float((hit & perturbed & unflagged).sum() / hit.sum()), 4)}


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


def run_route(
    agent,
    route: Route,
    seed: int = 0,
    *,
    config: SimConfig = SimConfig(),
    progress: bool = True,
    sim: Simulation | None = None,
    max_frames: int | None = None,
    detector: Detector | None = None,
    watch_rule: WatchRule | None = None,
    agent_timeout: float | None = None,
    video: RunVideo | None = None,
    spec: dict | None = None,
) -> RunLog:
    """Drive `agent` along `route` until it is completed, deviates, is blocked or times out.

    `max_frames` cuts the run short (for benchmarks); such a run's status is "cut". A `detector` sees
    every observation the agent sees (before the agent acts); each frame it labels as an attack is an alarm, and
    result.json's `watch` holds where `watch_rule` (the gate's, gate.rule.GATE_RULE; a watching detector needs one)
    would have alarmed on its scores. An agent that is a sim.contracts.Gate runs its own detector.
    A plugin that raises, exits or breaks its contract (an agent returning something other than a Control, an
    attack returning other cameras than uint8 of the input's shape, a detector returning anything but four
    probabilities), or an agent that takes longer than `agent_timeout` seconds in one act(), ends the route with
    status agent_error / attack_error / detector_error / agent_timeout, scored as driven. A Ctrl-C ends it as
    "interrupted", scored as driven, and so does a SIGTERM to the main process (RunLog.interrupted_by says which).
    A `video` (reports.video.RunVideo, open) receives every frame it wants.
    `spec` (testbed.runspec.RunSpec's fields, for this one route) is recorded in the result, so that
    testbed.rerun can drive the run again from result.json alone.
    """
    if detector is not None and watch_rule is None:
        raise ValueError("a watching detector needs the alarm rule its run's `watch` applies (gate.rule.GATE_RULE)")
    wall0 = time.perf_counter()
    own_sim = sim is None
    sim = sim or Simulation(route, seed, config)
    try:
        with ctrl_c_ends_the_route():
            drive = Drive(agent, route, seed, sim, detector=detector, watch_rule=watch_rule, agent_timeout=agent_timeout, video=video, progress=progress)
            drive.run(max_frames)
        log = drive.log(wall0)
    finally:
        if own_sim:
            sim.close()
    log.result = {
        **({"spec": spec} if spec is not None else {}),
        **log.result,
        "learned_files": learned_files(agent, detector, sim.cfg.attack),
        "provenance": {**provenance(), "texture_cache": texture_cache_digest(sim.town)},  # the world the cameras saw
    }
    return log


@contextmanager
def ctrl_c_ends_the_route():
    """While in the block, Ctrl-C raises Interrupted (so a KeyboardInterrupt that user code raises is told apart), and
    so does SIGTERM (what `timeout`, `kill` and schedulers send) in a main process; its argument is the signal's
    number. A pool's worker keeps its SIGTERM: the pool that ends it is not asking for a score."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise Interrupted(signum)

    signals = (signal.SIGINT, signal.SIGTERM) if multiprocessing.parent_process() is None else (signal.SIGINT,)
    previous = {s: signal.signal(s, interrupt) for s in signals}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


class Drive:
    """One run in progress: its plugins, simulation and criteria, and what it records each tick."""

    def __init__(
        self,
        agent,
        route: Route,
        seed: int,
        sim: Simulation,
        *,
        detector: Detector | None,
        watch_rule: WatchRule | None,
        agent_timeout: float | None,
        video: RunVideo | None,
        progress: bool,
    ) -> None:
        self.agent, self.route, self.seed, self.sim, self.detector, self.video = agent, route, seed, sim, detector, video
        self.watch_rule, self.agent_timeout = watch_rule, agent_timeout
        self.gate: Gate | None = agent if detector is None and isinstance(agent, Gate) else None  # a gate runs its own detector
        self.step: GateStep | None = None  # the gate's verdict on the frame the agent last answered
        self.privileged = bool(getattr(agent, "privileged", False))
        self.criteria = Criteria(route, sim.town)
        self.fault: PluginFault | None = None  # a plugin's failure, as the Leaderboard's "Agent crashed": the route ends, scored as driven
        self.fault_frame = 0
        self.interrupted: int | None = None  # the signal of a Ctrl-C or SIGTERM: the route ends, scored as driven
        self.alarms: list[dict] = []  # alarm events
        self.alarm_labels: list[int] = []  # per observed frame: the detector's label (0 benign), whether it alarmed, whether the fallback drove
        self.alarm_flags: list[bool] = []
        self.attack_p: list[float] = []  # per observed frame: the detector's attack probability, 1 - P(benign)
        self.fallback_flags: list[bool] = []
        self.fallback_stops: list[dict] = []  # where the fallback brought the car to rest
        self.at_rest = False
        self.rows: list[tuple] = []  # per tick: frame, time, x, y, yaw, speed, lane deviation
        self.snapshots: list[tuple[int, np.ndarray, str]] = []
        self.lights_ahead = [st["s"] for st in route_stops(route, sim.town) if st["light"] is not None]
        self.last_busy = -(10**9)
        self.pending: list[str] = []  # infractions not yet shown in the video
        self.agent_time = self.criteria_time = self.detector_time = self.loop_seconds = 0.0
        self.bar = tqdm(total=100, desc=f"{getattr(agent, 'name', 'agent')} {route.name}", unit="%", disable=not progress, leave=False)
        self.shown = 0
        self.obs = None

    def run(self, max_frames: int | None) -> None:
        """Reset the plugins and the world, then tick until the criteria end the route, a plugin fails, Ctrl-C or `max_frames`."""
        try:
            self.start()
            loop0 = time.perf_counter()
            try:
                while self.fault is None:
                    self.tick(self.decide())
                    if self.criteria.done or (max_frames is not None and self.sim.frame >= max_frames):
                        break
            finally:
                self.loop_seconds = time.perf_counter() - loop0
        except PluginFault as f:
            if self.fault is None:
                self.fault, self.fault_frame = f, int(self.sim.frame)
        except Interrupted as e:
            self.interrupted = e.args[0] if e.args else signal.SIGINT
        self.bar.close()

    def start(self) -> None:
        """Reset the agent and the watching detector for the route, then the world (its first observation may be attacked)."""
        try:
            call_plugin("agent", self.agent.reset, self.route, np.random.default_rng([self.seed, AGENT_STREAM]))
            if self.detector is not None:
                call_plugin("detector", self.detector.reset, self.route, np.random.default_rng([self.seed, 0xDE7]))
        except PluginFault as f:
            self.fault, self.fault_frame = f, 0
        self.obs = self.sim.reset()
        self.snapshots.append((0, self.obs.cameras.copy(), "start"))

    def decide(self) -> Control:
        """The detector scores the observation, then the agent answers it (PluginFault when either fails)."""
        obs = self.obs
        if self.detector is not None:
            td = time.perf_counter()
            scores = checked_scores(call_plugin("detector", self.detector.observe, obs))
            self.detector_time += time.perf_counter() - td
            self.note(scores, obs.frame, int(np.argmax(scores)) != 0)
        t0 = time.perf_counter()
        args = (obs, self.sim.world_view()) if self.privileged else (obs,)
        try:
            with time_limit(self.agent_timeout) if self.agent_timeout else NO_LIMIT:
                returned = call_plugin("agent", self.agent.act, *args)
        except AgentTimeout as e:
            raise PluginFault("agent", e) from None
        try:
            control = as_control(returned)
        except TypeError as e:  # the contract broken: no user frames to show
            raise PluginFault("agent", e) from None
        self.agent_time += time.perf_counter() - t0
        if self.gate is not None:
            self.step = self.gate.last_step()
            self.note(self.step.scores, obs.frame, self.step.alarmed, self.step.failed_check, self.step.alarm_check)
            self.fallback_flags.append(bool(self.step.in_fallback))
        if self.video is not None and self.video.wants(obs.frame):
            fallback = self.step.fallback if self.step is not None else None
            self.video.add(
                video_frame(self.sim, obs, alarm_label=self.alarm_labels[-1] if self.alarm_labels else 0, fallback=fallback, infractions=self.pending)
            )
            self.pending = []
        return control

    def note(self, scores: np.ndarray, frame: int, alarmed: bool, failed_check: str | None = None, alarm_check: str | None = None) -> None:
        """Record the detector's verdict on a frame (an alarm below the arg-max names the likeliest attack; one that
        stands on a check of the gate's own, the camera challenge or the lidar check, names that check)."""
        label = int(np.argmax(scores)) if alarmed else 0
        if alarmed and label == 0:
            label = 1 + int(np.argmax(scores[1:]))
        self.alarm_labels.append(label)
        self.alarm_flags.append(alarmed)
        self.attack_p.append(1.0 if failed_check else 1.0 - float(scores[0]))  # what the gate's rule read
        if alarmed:
            score = 1.0 if failed_check else round(float(scores[label]), 4)  # a failed check is what the rule read: certain
            self.alarms.append({"frame": frame, "label": alarm_check or DETECTOR_LABELS[label], "score": score})

    def tick(self, control: Control) -> None:
        """Step the world with the agent's control, score the tick, and record it."""
        self.obs = self.sim.step(control)
        t1 = time.perf_counter()
        tick = self.sim.tick()
        new_events = self.criteria.update(tick)
        self.criteria_time += time.perf_counter() - t1
        self.rows.append((tick.frame, tick.time, tick.x, tick.y, tick.yaw, tick.speed, self.criteria.lane_dev.values[-1]))
        if self.gate is not None:
            self.note_stop(tick)
        if self.video is not None:
            self.pending += new_events
        self.snapshot(tick.frame, new_events)
        pct = int(self.criteria.completion.percentage)
        if pct > self.shown:
            self.bar.update(pct - self.shown)
            self.shown = pct

    def note_stop(self, tick) -> None:
        """Record each place the fallback brings the car to rest: frame, position, and whether it stands inside a
        junction or on a zebra (judged on the town's map, which the fallback never sees)."""
        if tick.speed > 0.3:
            self.at_rest = False
        elif tick.speed < 0.05 and self.step.stopping and not self.at_rest:
            self.at_rest = True
            place = stop_place(self.sim.town, tick.x, tick.y, tick.yaw, (CAR.length, CAR.width))
            self.fallback_stops.append({"frame": tick.frame, "x": round(tick.x, 2), "y": round(tick.y, 2), **place})

    def snapshot(self, frame: int, new_events: list[str]) -> None:
        """Keep the cameras of a frame worth showing: an infraction, a signal head in view, busy traffic, or every SNAPSHOT_EVERY frames."""
        cams = self.obs.cameras
        if new_events:
            self.snapshots.append((frame, cams.copy(), "infraction:\n" + ", ".join(infraction_name(k) for k in new_events)))
        elif self.lights_ahead and 0.0 < self.lights_ahead[0] - self.route.accum[self.criteria.completion.index] <= 16.0:
            self.snapshots.append((frame, cams.copy(), "light"))
            self.lights_ahead.pop(0)
        elif frame - self.last_busy >= 300 and busy_view(self.sim):
            self.snapshots.append((frame, cams.copy(), "traffic"))  # vehicles and pedestrians ahead
            self.last_busy = frame
        elif frame % SNAPSHOT_EVERY == 0:
            self.snapshots.append((frame, cams.copy(), "periodic"))

    def status(self) -> str:
        """How the route ended: the criteria's verdict, "cut", "interrupted", or SOURCE_error / agent_timeout."""
        if self.fault is not None:
            return "agent_timeout" if isinstance(self.fault.error, AgentTimeout) else f"{self.fault.source}_error"
        return "interrupted" if self.interrupted is not None else (self.criteria.done or "cut")

    def trace(self) -> dict[str, np.ndarray]:
        """The per-frame trace: the rows, and whether each row's observation was attacked, alarmed, answered by the fallback."""
        rows, sim = self.rows, self.sim
        columns = ("frame", "time", "x", "y", "yaw", "speed", "lane_deviation")
        trace = {k: np.array([r[i] for r in rows], int if k == "frame" else float) for i, k in enumerate(columns)}
        trace["attacked"] = np.array(sim.attacked[1 : len(rows) + 1], bool)  # whether the observation of each row's frame was attacked
        if sim.cfg.attack is not None:  # and by how much: mean |attacked - clean| in grey levels (0: sent clean)
            trace["perturbation"] = np.array(sim.perturbation[1 : len(rows) + 1], np.float64)
        if self.alarm_flags:  # the detector's label of each row's frame (-1: the last frame, never observed)
            seen = self.alarm_labels[1 : len(rows) + 1]
            trace["detector_label"] = np.array(seen + [-1] * (len(rows) - len(seen)), np.int8)
            p = self.attack_p[1 : len(rows) + 1]  # and its attack probability (NaN: never observed), to choose alarm rules offline
            trace["attack_p"] = np.array(p + [np.nan] * (len(rows) - len(p)), np.float64)
        if self.gate is not None:  # whether the fallback, not the agent, answered each row's frame (False: the last, never observed)
            held = self.fallback_flags[1 : len(rows) + 1]
            trace["fallback"] = np.array(held + [False] * (len(rows) - len(held)), bool)
        return trace

    def watch(self, trace: dict[str, np.ndarray], driven_m: float) -> dict:
        """A watched run's `watch`: the gate's rule over the trace's frames (no attack_p where the detector saw none)."""
        return watch_summary(trace.get("attack_p", np.full(len(trace["frame"]), np.nan)), trace["frame"], driven_m=driven_m, rule=self.watch_rule)

    def log(self, wall0: float) -> RunLog:
        """The run's result.json dict, trace and snapshots."""
        sim, criteria = self.sim, self.criteria
        gate = self.gate.report() if self.gate is not None else None
        if gate is not None:  # the gate timed its detector inside act()
            self.detector_time = gate.detector_seconds
            self.agent_time -= self.detector_time
        sim.times.add("agent", self.agent_time)
        sim.times.add("criteria", self.criteria_time)
        watched = self.detector is not None or gate is not None
        if watched:
            sim.times.add("detector", self.detector_time)
        trace = self.trace()
        R = float(criteria.completion.percentage)
        infractions = criteria.infractions()
        outside = float(criteria.outside.percentage)
        P = infraction_penalty(infractions, outside)
        ldev = np.abs(trace["lane_deviation"])
        status = self.status()
        frames = int(sim.frame)
        driver = self.agent if gate is None else gate.agent
        attack = sim.cfg.attack
        driven_m = self.route.length_m * R / 100.0
        result = {
            "agent": getattr(driver, "name", type(driver).__name__),  # a gated agent: the agent it wraps (detector, fallback below)
            "route": self.route.name,
            "seed": self.seed,
            "traffic": sim.cfg.traffic,
            "attack": {
                "name": getattr(attack, "name", "none"),
                "interval": sim.cfg.schedule.interval if attack else None,
                "start": sim.cfg.schedule.start if attack else None,
                "params": attack_params(attack),
                **(perturbation_summary(sim.attacked[: len(self.rows)], sim.perturbation[: len(self.rows)]) if attack else {}),
            },
            "detector": detector_name(self.detector if gate is None else gate.detector),
            "fallback": gate.fallback if gate is not None else "none",
            "gate": gate.settings if gate is not None else None,
            "route_length_m": round(self.route.length_m, 2),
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
            "criteria_table": criteria_row_of(infractions, R=R, outside=outside, status=status),
            "attacked_frames": int(sum(sim.attacked[: len(self.rows)])),  # attacked observations the agent answered (not the last, unanswered one)
            "alarms": alarm_spans(self.alarms),
            **(alarm_summary(sim.attacked[: len(self.alarm_flags)], self.alarm_flags, fallback=self.fallback_flags, driven_m=driven_m) if watched else {}),
            **({"watch": self.watch(trace, driven_m)} if self.detector is not None else {}),
            **({"fallback_stops": self.fallback_stops} if gate is not None else {}),
            **(unflagged_summary(sim, self.attack_p, gate.threshold) if gate is not None and attack is not None else {}),
            "control_clipped": sim.control_clipped,
            "control_nonfinite": sim.control_nonfinite,
            "wall_seconds": round(time.perf_counter() - wall0, 2),
            "ticks_per_second": round(frames / max(self.loop_seconds, 1e-9), 2),
            "ms_per_stage": {k: round(1000 * v / max(frames, 1), 3) for k, v in sim.times.totals.items()},
        }
        if self.fault is None:
            return RunLog(result, trace, self.snapshots, interrupted_by=self.interrupted)
        error = self.fault.error
        result[f"{self.fault.source}_error"] = {"type": type(error).__name__, "message": str(error)[:500], "frame": self.fault_frame}
        return RunLog(result, trace, self.snapshots, self.fault.source, self.fault.frames)


def video_frame(sim: Simulation, obs, *, alarm_label: int, fallback: str | None, infractions: list[str]) -> VideoFrame:
    """What the video shows of the frame the agent just answered: its cameras and the world at that moment, and
    the fallback that answered it instead of the agent (None: the agent did)."""
    e, p = sim.ego, sim.cfg.vehicle
    return VideoFrame(
        frame=obs.frame,
        time=obs.time,
        speed=obs.speed,
        command=obs.command,
        cameras=obs.cameras,
        ego=(e.x, e.y, e.yaw),
        ego_size=(p.length, p.width),
        vehicles=sim.traffic.vehicle_array(),
        walkers=sim.traffic.walker_array(),
        attacked=bool(sim.attacked[-1]),
        alarm=DETECTOR_LABELS[alarm_label] if alarm_label else None,
        fallback=fallback,
        infractions=infractions,
    )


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


def criteria_row_of(infractions: dict, *, R: float, outside: float, status: str) -> dict:
    """The appendix-table row of a run (see reports.tables.criteria_row)."""
    return criteria_row(
        {
            "infractions": infractions,
            "route_completion": R,
            "outside_route_lanes_pct": outside,
            "route_deviation": status == "route_deviation",
            "vehicle_blocked": status == "blocked",
            "route_timeout": status == "timeout",
        }
    )
