"""A record may come from a stranger, so `check_record` is the one gate a result.json passes before a rerun acts on
it: a complete spec naming registered plugins only (code it names runs only when the user trusts it), results, and
learned files that are the project's own (what a record says of how it was made is core.provenance)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import PurePosixPath
from typing import TYPE_CHECKING

from core.cli import UsageError

if TYPE_CHECKING:
    from testbed.runspec import RunSpec

DIGEST = re.compile(r"[0-9a-f]{64}")  # a sha256, as records write it
LEARNED_PACKAGES = ("agents", "attacks", "detectors", "adaptive")  # where the project keeps its learned files
LEARNED_SUFFIXES = (".safetensors", ".npz", ".json")  # weights, ghost banks, the detectors' rig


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
    from core.result_schema import RERUNNABLE, check  # jsonschema loads only where a record is checked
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
