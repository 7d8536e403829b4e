"""What a result.json says of how it was made: the learned files the run loaded and the code, lock, Python and CPU
that ran it, so that a published number can be traced to what made it and rerun from its record (testbed.rerun)."""

from __future__ import annotations

import platform
import re
import subprocess
import sys
import time
from functools import lru_cache
from importlib import metadata
from pathlib import Path

from core.cpu import cpu_flags, pins_for
from core.io import file_sha256 as file_digest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("numpy", "torch", "opencv-python-headless", "pybullet", "scipy", "gymnasium")  # the libraries whose kernels make the bits
SIMD = re.compile(r"^(avx|fma|sse|ssse|amx|f16c|bmi|gfni|vaes|vpclmul)")  # the CPU flags that choose those kernels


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
