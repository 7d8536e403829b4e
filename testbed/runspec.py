"""One run specification (agent, routes, seed, traffic, attack, schedule, cameras), built from the command
line once and consumed by `testbed.route`, `testbed.bench` and `testbed.sweep`, so a new option is added here only."""

from __future__ import annotations

import argparse
import hashlib
import math
import re
import unicodedata
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np

from attacks import ATTACKS, make_attack
from attacks.esia import SEVERITY
from attacks.snal import EPSILONS
from core.cli import UsageError
from core.plugins import PluginLoadError, instantiate, load_plugin_class
from gate.gate import FALLBACKS
from sim.challenge import MAX_DELTA, MIN_DELTA, ExposureChallenge
from sim.contracts import Attack, Schedule
from sim.sensors import CameraConfig
from sim.simulation import TRAFFIC_PRESETS, SimConfig
from worlds.lighting import LIGHTINGS, lighting
from worlds.routes import Route, load_route

CAMERA_SIDE = (16, 1024)  # px: valid range of each camera side
MAX_AGENT_TIMEOUT = 3600.0  # s: the longest --agent-timeout (the interval timer takes no more than a finite number)
FALLBACK_MODES = ("none", *FALLBACKS)
WHITE_BOX = ("adaptive", "adaptive_structured")  # attacks that know the agent's and the detector's networks (adaptive/)
EXPOSURE = (0.25, 4.0)  # valid camera gains
MAX_CAMERA_NOISE = 64.0  # the largest pixel-noise standard deviation, in 0-255 units
TYPE_NAMES = {int: "an integer", float: "a number", str: "a string", bool: "true or false"}


class AttackLoadError(PluginLoadError):
    """A user attack that cannot be loaded or built (one line)."""


def build_attack(name: str, epsilon: int = 8, severity: str = "high", interval: int = 1, *, detector: str = "none") -> Attack | None:
    """A registered attack by name (with the paper's parameters), or a user's `path/to/file.py:Class` or
    `package.module:Class` built with no arguments; None for 'none'. AttackLoadError / ValueError on failure.
    The adaptive attacks target the run's `detector` where a generator is fitted to it (a shipped detector's
    name), else the shipped ad2; `adaptive_structured` is the one barred from colour changes."""
    if name in WHITE_BOX:  # it sees the agent and the detector, so it lives outside attacks/
        from adaptive.attack import Adaptive
        from adaptive.train import DETECTORS

        target = detector if detector in DETECTORS else "ad2"
        return Adaptive(epsilon=epsilon, interval=interval, detector=target, structured=name == "adaptive_structured")
    if name in ATTACKS or ":" not in name:
        return make_attack(name, epsilon=epsilon, severity=severity)
    cls = load_plugin_class(name, dict.fromkeys(ATTACKS, ""), "attack", error=AttackLoadError)  # the registered names, for its message
    attack = instantiate(cls, name, "attack", AttackLoadError)
    if not callable(attack):
        raise AttackLoadError(f"attack {name!r} is not callable: an attack is called as attack(cameras, rng) -> cameras")
    return attack


def slug(text: str) -> str:
    """A safe folder-name part: letters, digits, '-', '_' and '.' only, never '..' at its ends (an agent's name or spec
    may be a path). Other letters are transliterated where they can be (é: e), and a name that had any gets a short
    hash of itself, so two names that differ only there never share a folder."""
    ascii_text = unicodedata.normalize("NFKD", text).encode("ascii", "ignore").decode()
    safe = re.sub(r"[^A-Za-z0-9._-]+", "-", ascii_text).strip("-.") or "agent"
    if text.isascii():
        return safe
    return f"{safe}-{hashlib.sha256(text.encode('utf-8', 'surrogatepass')).hexdigest()[:8]}"


@dataclass(frozen=True)
class Option:
    """How one run option is offered. Every option is a flag of `testbed.route` and `testbed.bench` (--NAME, '_' as
    '-', its type the default's, a bool a switch that is off by default) and a key of result.json's spec; the marks
    say where else it goes."""

    help: str  # the flag's --help text
    choices: tuple | None = None  # the values the command line offers (RunSpec.check() checks every value, whatever the path)
    env: bool = True  # a keyword argument of the Gymnasium env (testbed.env.TownDrive)
    grid: bool = False  # a key of a sweep's grid configurations (testbed.sweep --grid, the presets)
    sweep: bool = False  # a flag of testbed.sweep, the same for all its runs
    later: bool = False  # added after runs were recorded: a record may lack it (it ran with the default)


def option(default, help: str, **marks) -> Any:
    """A RunSpec field with its default and how it is offered (Option's help, choices and marks)."""
    return field(default=default, metadata={"option": Option(help, **marks)})


@dataclass(frozen=True)
class RunSpec:
    """Everything that decides a closed-loop run; the same spec gives the same run, bit for bit. Each field is one
    run option, declared once here: the command lines, the env, the sweep and result.json take theirs from it."""

    agent: str = option("expert", "expert, fuser, safety, lidar, or path/to/file.py:Class, or package.module:Class", env=False)
    route: str = option("town1/route0", "TOWN/routeK or TOWN/smoke")  # a comma-separated list for several (testbed.route)
    seed: int = option(0, "seed of every random choice in the run")
    traffic: str = option("dense", "traffic preset (none, light, dense)", choices=TRAFFIC_PRESETS, sweep=True)
    attack: str = option("none", f"camera attack: {', '.join((*ATTACKS, *WHITE_BOX))}, or path/to/file.py:Class, or package.module:Class", grid=True)
    interval: int = option(1, "attack every D-th frame (1 = continuous)", grid=True)
    attack_start: int = option(0, "first attacked frame", grid=True)
    epsilon: int = option(8, "SNAL l-inf bound", choices=EPSILONS, grid=True)
    severity: str = option("high", "ESIA strips: 3 / 6 / 15", choices=tuple(SEVERITY), grid=True)
    width: int = option(160, "camera image width", sweep=True)
    height: int = option(96, "camera image height", sweep=True)
    blank_cameras: bool = option(False, "replace every camera image by mid-grey", env=False, sweep=True)
    lighting: str = option("noon", "the light the town is seen under (benign variation, not an attack)", choices=tuple(LIGHTINGS), grid=True, later=True)
    exposure: float = option(1.0, f"camera gain on every pixel ({EXPOSURE[0]:g}-{EXPOSURE[1]:g}; 1: none)", grid=True, later=True)
    camera_noise: float = option(0.0, "camera pixel noise, standard deviation in 0-255 units (0: none)", grid=True, later=True)
    detector: str = option("none", "attack detector watching every frame: none, ad2, or path/to/file.py:Class (records alarms)", env=False)
    fallback: str = option(
        "none",
        "with --detector: on an alarm hand control to a fallback (brake: stop, past any junction or zebra; "
        "hold: drive on the last clean frame, then brake; lidar: drive on without cameras)",
        choices=FALLBACK_MODES,
        env=False,
    )
    challenge: float = option(
        0.0,
        f"with a --fallback: vary the cameras' exposure by up to this share every frame, in a pattern from the seed, and "
        f"check each frame honours it (a delayed, replayed or frozen feed does not); 0: off, else {MIN_DELTA:g} to {MAX_DELTA:g}",
        env=False,
        grid=True,
        later=True,
    )
    lidar_check: bool = option(
        False,
        "with a --fallback: check what each camera shows against the lidar (detectors.lidar_check); a frame it contradicts, "
        "like one failing --challenge, hands the car to the camera-free driver",
        env=False,
        grid=True,
        later=True,
    )
    agent_timeout: float = option(0.0, "seconds one act() may take; past it the route ends as agent_timeout (0: no limit)", env=False)

    @classmethod
    def options(cls, mark: str | None = None) -> dict[str, type]:
        """The run options, in order, with the type of each value; with `mark` ("env", "grid", "sweep" or "later")
        only those its Option marks so."""
        return {f.name: type(f.default) for f in fields(cls) if mark is None or getattr(f.metadata["option"], mark)}

    def record(self, route: str) -> dict:
        """The spec of one run on `route`, as result.json records it."""
        return asdict(replace(self, route=route))

    @classmethod
    def from_record(cls, record: dict) -> RunSpec:
        """The spec a result.json recorded, checked as the command line's is; UsageError (one line) if it is not a
        complete spec this version can run: a missing or unknown key, a value of the wrong type or out of range."""
        if not isinstance(record, dict):
            raise UsageError("the record's 'spec' is not an object")
        types = cls.options()
        unknown = sorted(set(record) - set(types))
        if unknown:
            raise UsageError(f"the record's spec has keys this version does not know ({', '.join(map(str, unknown))}): it was made by another version")
        later = cls.options("later")
        missing = [key for key in types if key not in record and key not in later]
        if missing:
            raise UsageError(f"the record's spec lacks {', '.join(missing)}: it is not a complete run spec")
        values = {}
        for key, value in record.items():
            want = types[key]
            if want is float and type(value) is int:
                value = float(value)
            if type(value) is not want:
                raise UsageError(f"the record's spec has {key} = {value!r:.60}, not {TYPE_NAMES[want]}")
            values[key] = value
        spec = cls(**values)
        spec.check()
        return spec

    def route_names(self) -> list[str]:
        """The route names in the spec, in order; UsageError on an empty entry or a route given twice."""
        names = [name.strip() for name in self.route.split(",")]
        if not any(names):
            raise UsageError("no route given")
        if not all(names):
            raise UsageError(f"--route {self.route!r} has an empty entry between its commas")
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise UsageError(f"--route names {', '.join(twice)} more than once: each route is driven once into its own folder")
        return names

    def routes(self) -> list[Route]:
        """Load the routes (ValueError on an unknown one)."""
        return [load_route(name) for name in self.route_names()]

    def check(self) -> None:
        """Raise UsageError with one line if any value has the wrong type or is out of range (the CLIs and the
        Gymnasium env validate through here, so both accept and refuse the same runs)."""
        for key, want in self.options().items():
            value = getattr(self, key)
            if want is float:
                ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
            else:
                ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool) if want is int else type(value) is want
            if not ok:
                raise UsageError(f"{key} must be {TYPE_NAMES[want]}, got {value!r:.60}")
        self.route_names()
        lo, hi = CAMERA_SIDE
        if not (lo <= self.width <= hi and lo <= self.height <= hi):
            raise UsageError(f"camera size {self.width}x{self.height} out of range; valid: {lo}..{hi} per side")
        if self.seed < 0:
            raise UsageError(f"seed must be a non-negative integer, got {self.seed}")
        if self.traffic not in TRAFFIC_PRESETS:
            raise UsageError(f"unknown traffic {self.traffic!r}; valid: {', '.join(TRAFFIC_PRESETS)}")
        if self.interval < 1 or self.attack_start < 0:
            raise UsageError(f"the attack schedule needs --interval >= 1 and --attack-start >= 0, got {self.interval} and {self.attack_start}")
        if self.epsilon not in EPSILONS:
            raise UsageError(f"SNAL epsilon must be one of {', '.join(map(str, EPSILONS))}, got {self.epsilon}")
        if self.severity not in SEVERITY:
            raise UsageError(f"unknown ESIA severity {self.severity!r}; valid: {', '.join(SEVERITY)}")
        if not (math.isfinite(self.agent_timeout) and 0 <= self.agent_timeout <= MAX_AGENT_TIMEOUT):
            raise UsageError(f"--agent-timeout must be 0 (no limit) to {MAX_AGENT_TIMEOUT:g} seconds, got {self.agent_timeout}")
        if self.lighting not in LIGHTINGS:
            raise UsageError(f"unknown lighting {self.lighting!r}; valid: {', '.join(LIGHTINGS)}")
        if not (math.isfinite(self.exposure) and EXPOSURE[0] <= self.exposure <= EXPOSURE[1]):
            raise UsageError(f"--exposure must be a camera gain from {EXPOSURE[0]:g} to {EXPOSURE[1]:g}, got {self.exposure}")
        if not (math.isfinite(self.camera_noise) and 0 <= self.camera_noise <= MAX_CAMERA_NOISE):
            raise UsageError(f"--camera-noise must be a standard deviation from 0 to {MAX_CAMERA_NOISE:g} (0-255 units), got {self.camera_noise}")
        if self.fallback not in FALLBACK_MODES:
            raise UsageError(f"unknown fallback {self.fallback!r}; valid: {', '.join(FALLBACK_MODES)}")
        if self.fallback != "none" and self.detector == "none":
            raise UsageError("--fallback needs a --detector to gate it (e.g. --detector ad2)")
        if not (math.isfinite(self.challenge) and 0 <= self.challenge <= MAX_DELTA):
            raise UsageError(f"--challenge must be an exposure swing from 0 (off) to {MAX_DELTA:g}, got {self.challenge}")
        if self.challenge > 0 and self.fallback == "none":
            raise UsageError("--challenge is the gate's: it needs a --fallback (and a --detector)")
        if self.challenge > 0 and self.challenge < MIN_DELTA:
            raise UsageError(
                f"--challenge below {MIN_DELTA:g} moves most pixels by less than a grey level, so a live camera could not answer it; got {self.challenge}"
            )
        if self.lidar_check and self.fallback == "none":
            raise UsageError("--lidar-check is the gate's: it needs a --fallback (and a --detector)")
        if self.challenge > 0 and self.blank_cameras:
            raise UsageError("--challenge with --blank-cameras: a blank frame carries no exposure to check")

    def sim_config(self) -> SimConfig:
        """The simulation settings of the spec, with its attack built (ValueError on a bad attack)."""
        self.check()
        attack = build_attack(self.attack, epsilon=self.epsilon, severity=self.severity, interval=self.interval, detector=self.detector)
        camera = replace(
            CameraConfig(),
            width=self.width,
            height=self.height,
            lighting=lighting(self.lighting),
            exposure=float(self.exposure),
            noise=float(self.camera_noise),
        )
        return SimConfig(
            camera=camera,
            traffic=self.traffic,
            blank_cameras=self.blank_cameras,
            attack=attack,
            schedule=Schedule(self.interval, self.attack_start),
            challenge=self.exposure_challenge(),
        )

    def exposure_challenge(self) -> ExposureChallenge | None:
        """The run's camera challenge (the same gains for the cameras and the gate), or None when it is off."""
        return ExposureChallenge(self.seed, self.challenge) if self.challenge > 0 else None

    def make_agent(self):
        """Instantiate the spec's agent (agents.registry.AgentLoadError on failure); with a fallback, the agent
        wrapped in the detector gate, which then runs the detector itself."""
        from agents.registry import load_agent

        self.check()
        agent = load_agent(self.agent)
        if self.fallback == "none":
            return agent
        from detectors import make_detector
        from gate.gate import GatedAgent

        lidar_check = None
        if self.lidar_check:
            from detectors.lidar_check import LidarCheck

            lidar_check = LidarCheck()
        return GatedAgent(agent, make_detector(self.detector), self.fallback, challenge=self.exposure_challenge(), lidar_check=lidar_check)

    def make_detector(self):
        """Instantiate the spec's detector that only watches, or None: none given, or the gate runs it
        (detectors.DetectorLoadError on failure)."""
        if self.detector == "none" or self.fallback != "none":
            return None
        from detectors import make_detector

        return make_detector(self.detector)


def add_run_arguments(p: argparse.ArgumentParser, multi_route: bool = False, mark: str | None = None) -> None:
    """The command-line options of a RunSpec, one per field, with its defaults (with `mark`, only the options it
    marks, e.g. "sweep"); `multi_route`: --route takes a comma-separated list."""
    names = RunSpec.options(mark)
    for f in fields(RunSpec):
        if f.name not in names:
            continue
        how = f.metadata["option"]
        flag = "--" + f.name.replace("_", "-")
        several = "; a comma-separated list runs several" if multi_route and f.name == "route" else ""
        if type(f.default) is bool:
            p.add_argument(flag, action="store_true", help=how.help)
        else:
            p.add_argument(flag, type=type(f.default), default=f.default, choices=how.choices, help=how.help + several)


def spec_from_args(args: argparse.Namespace, mark: str | None = None, **values) -> RunSpec:
    """The RunSpec of the options add_run_arguments added with the same `mark` (each field has the option of its
    name); `values` set others, the rest keep their defaults."""
    return RunSpec(**{name: getattr(args, name) for name in RunSpec.options(mark)}, **values)


def registered_plugins() -> dict[str, tuple[str, ...]]:
    """The names a record may give each kind of plugin without --trust-plugins: the built-in ones (no user code)."""
    from agents.registry import REGISTERED
    from detectors import DETECTORS

    return {"agent": tuple(REGISTERED), "attack": (*ATTACKS, *WHITE_BOX), "detector": ("none", *DETECTORS)}
