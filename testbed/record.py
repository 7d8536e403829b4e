"""What a result.json says of how it was made: the learned files the run loaded and the code, lock, Python and CPU
that ran it, so that a published number can be traced to what made it and rerun from its record (testbed.rerun).

A record may come from a stranger, so `check_record` is the one gate it passes before a rerun acts on it: a complete
spec naming registered plugins only (code it names runs only when the user trusts it), results, and learned files
that are the project's own."""

from __future__ import annotations

import platform
import re
import subprocess
import sys
import time
from dataclasses import dataclass
from functools import lru_cache
from importlib import metadata
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING

from reports.io import file_sha256 as file_digest
from testbed.cli import UsageError
from testbed.cpu import cpu_flags, pins_for

if TYPE_CHECKING:
    from testbed.runspec import RunSpec

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("numpy", "torch", "opencv-python-headless", "pybullet", "scipy", "gymnasium")  # the libraries whose kernels make the bits
SIMD = re.compile(r"^(avx|fma|sse|ssse|amx|f16c|bmi|gfni|vaes|vpclmul)")  # the CPU flags that choose those kernels
DIGEST = re.compile(r"[0-9a-f]{64}")  # a sha256, as records write it
LEARNED_PACKAGES = ("agents", "attacks", "detectors", "adaptive")  # where the project keeps its learned files
LEARNED_SUFFIXES = (".safetensors", ".npz", ".json")  # weights, ghost banks, the detectors' rig


def repo_name(path: Path | str) -> str:
    """A file's path relative to the repository when it lies inside it (how records name the shipped files), else absolute."""
    p = Path(path).resolve()
    try:
        return p.relative_to(REPO).as_posix()
    except ValueError:
        return str(p)


def learned_files(*plugins) -> dict[str, str]:
    """{file: sha256} of the learned data (weights, ghost banks) the given agents, detectors and attacks loaded.

    A plugin says what it loaded in a `learned_files` mapping of paths to digests (a user's plugin may too)."""
    out: dict[str, str] = {}
    for plugin in plugins:
        files = getattr(plugin, "learned_files", None)
        if isinstance(files, dict):
            out.update({repo_name(k): str(v) for k, v in files.items()})
    return dict(sorted(out.items()))


def changed_learned_files(recorded: dict[str, str]) -> dict[str, str | None]:
    """{file: its sha256 here, or None when it is not here} for each recorded learned file that is not, byte for byte,
    the file here (a record names repository files relative to the repository)."""
    changed = {}
    for name, digest in (recorded or {}).items():
        path = Path(name) if Path(name).is_absolute() else REPO / name
        now = file_digest(path) if path.is_file() else None
        if now != digest:
            changed[name] = now
    return changed


def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def code_version() -> dict:
    """The project's version, and its git commit and whether tracked files differ from it (None outside a clone)."""
    version = None
    pyproject = REPO / "pyproject.toml"
    if pyproject.is_file():
        found = re.search(r'^version\s*=\s*"([^"]+)"', pyproject.read_text(), re.M)
        version = found.group(1) if found else None
    commit = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain", "--untracked-files=no") if commit else None
    return {"version": version, "commit": commit, "dirty": None if status is None else bool(status)}


@lru_cache(maxsize=1)
def machine() -> dict:
    """The lock, the libraries actually installed, Python and the CPU (model, SIMD flags, the kernel caps in force)."""
    lock = REPO / "requirements.txt"
    model = None
    try:
        model = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("model name")), None)
    except OSError:
        pass
    flags = cpu_flags()
    packages = {}
    for name in PACKAGES:
        try:
            packages[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            packages[name] = None
    return {
        "requirements_sha256": file_digest(lock) if lock.is_file() else None,
        "packages": packages,
        "python": platform.python_version(),
        "platform": f"{sys.platform}-{platform.machine()}",
        "cpu": {
            "model": model or platform.processor() or None,
            "simd_flags": sorted(f for f in flags if SIMD.match(f)),
            "pins": pins_for(platform.machine(), flags),
        },
    }


def provenance() -> dict:
    """Where and when a run was made: code version, lock, libraries, Python, CPU and the date (UTC)."""
    return {**code_version(), **machine(), "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


@dataclass(frozen=True)
class Record:
    """A result.json that passed `check_record`: the spec to drive again, the learned files it names, and the whole
    record, to compare the new result with."""

    spec: RunSpec
    learned_files: dict[str, str]
    result: dict


def check_record(record, *, trust_plugins: bool = False) -> Record:
    """The parsed JSON of a result.json as a Record, or UsageError with one line naming what is wrong. Nothing here
    imports a plugin, reads a file or makes a folder; the record's agent, attack and detector must be registered
    names unless `trust_plugins`."""
    from testbed.result_schema import RERUNNABLE, check  # jsonschema loads only where a record is checked
    from testbed.runspec import RunSpec

    if not isinstance(record, dict) or "spec" not in record:
        raise UsageError("it records no run spec: it is not a result.json, or it was written before results recorded their spec")
    spec = RunSpec.from_record(record["spec"])
    if len(spec.route_names()) != 1:
        raise UsageError(f"the record's spec names routes {spec.route!r}: a result is one route's, so its spec names one")
    check(record, RERUNNABLE, "the record")
    for key in ("route", "seed", "traffic"):
        if record[key] != getattr(spec, key):
            raise UsageError(f"the record's {key} {record[key]!r:.60} is not its spec's ({getattr(spec, key)!r:.60}): the record is not one run's")
    if not trust_plugins:
        check_plugins(spec)
    return Record(spec, check_learned_files(record["learned_files"], trust_plugins=trust_plugins), record)


def check_plugins(spec: RunSpec) -> None:
    """UsageError unless the spec's agent, attack and detector are registered names; a name that is code (a file or a
    module) is refused saying what would have run and how to allow it."""
    from testbed.runspec import registered_plugins

    for kind, names in registered_plugins().items():
        name = getattr(spec, kind)
        if name in names:
            continue
        if ":" in name:
            what = f"the file {name.rpartition(':')[0]!r}" if name.rpartition(":")[0].endswith(".py") else f"the module {name.rpartition(':')[0]!r}"
            raise UsageError(
                f"the record's {kind} is {name!r:.200}: rerunning it would import and run {what:.200}, code the record names; "
                "if you trust the record, pass --trust-plugins to allow it"
            )
        raise UsageError(f"unknown {kind} {name!r:.60} in the record; valid: {', '.join(names)}")


def check_learned_files(files: dict, *, trust_plugins: bool = False) -> dict[str, str]:
    """A record's {file: sha256}, each digest 64 lowercase hex and each file a learned file of the project (a path
    in the repository under agents/, attacks/, detectors/ or adaptive/, no '..'), so checking them reads nothing
    else; with `trust_plugins`, also the files the trusted plugins recorded (any path without '..')."""
    for name, digest in files.items():
        if not isinstance(digest, str) or not DIGEST.fullmatch(digest):
            raise UsageError(f"the record's learned file {name!r:.100} has digest {digest!r:.80}, not a sha256 (64 lowercase hex digits)")
        path = PurePosixPath(name)
        if ".." in path.parts or "\\" in name or "\0" in name or not name:
            raise UsageError(f"the record's learned file {name!r:.100} is not a path in the repository")
        own = not path.is_absolute() and path.as_posix() == name and path.parts[0] in LEARNED_PACKAGES and path.suffix in LEARNED_SUFFIXES
        if not own and not trust_plugins:
            raise UsageError(
                f"the record's learned file {name!r:.100} is not one of the project's "
                f"(a repository path under {', '.join(p + '/' for p in LEARNED_PACKAGES)} ending {', '.join(LEARNED_SUFFIXES)}); "
                "its plugins' own files are read only with --trust-plugins"
            )
    return dict(files)
