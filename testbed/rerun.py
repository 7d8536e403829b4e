"""`python -m testbed.rerun PATH/result.json [--out DIR]`: drive a run again from its record alone and say whether
the new result equals the old one (minus wall-clock and provenance keys). Exit 0 identical, 1 different (naming the
first key that differs), 2 bad input. This is how a reader checks a published number against the code."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from testbed.cli import Parser, UsageError, fail, writable_dir
from testbed.plugins import PluginLoadError
from testbed.record import changed_learned_files
from testbed.runner import run_route, without_wall_clock
from testbed.runspec import RunSpec
from testbed.sweep import run_name

PROG = "python -m testbed.rerun"


def read_record(path: Path) -> dict:
    """A result.json as a dict with a run spec; UsageError naming what is wrong."""
    try:
        record = json.loads(path.read_text())
    except OSError as e:
        raise UsageError(f"cannot read {str(path)!r} ({e.strerror or e})") from None
    except ValueError as e:
        raise UsageError(f"{str(path)!r} is not valid JSON ({e})") from None
    if not isinstance(record, dict) or "spec" not in record:
        raise UsageError(f"{str(path)!r} records no run spec: it is not a result.json, or it was written before results recorded their spec")
    return record


def changed_files(recorded: dict) -> list[str]:
    """One line for each learned file of the record that is not, byte for byte, the file here."""
    return [
        f"{name} is not here (the record's sha256 {recorded[name][:12]}...)"
        if now is None
        else f"{name} differs from the record's (sha256 {now[:12]}... here, {recorded[name][:12]}... recorded)"
        for name, now in changed_learned_files(recorded).items()
    ]


def first_difference(old, new, where: tuple = ()) -> tuple | None:
    """The key path (keys and list indices, in the old record's order) of the first value the old record holds that the
    new result does not reproduce, or None. Keys only the new result has (a newer version records more) are not compared."""
    if isinstance(old, dict) and isinstance(new, dict):
        for key in old:
            if key not in new:
                return (*where, key)
            found = first_difference(old[key], new[key], (*where, key))
            if found is not None:
                return found
        return None
    if isinstance(old, list) and isinstance(new, list):
        for i, (a, b) in enumerate(zip(old, new)):
            found = first_difference(a, b, (*where, i))
            if found is not None:
                return found
        return None if len(old) == len(new) else (*where, min(len(old), len(new)))
    return None if old == new and type(old) is type(new) else where


def key_name(path: tuple) -> str:
    """A key path as text, e.g. infractions.collisions_vehicle[0].frame."""
    return "".join(f"[{p}]" if isinstance(p, int) else (f".{p}" if i else str(p)) for i, p in enumerate(path)) or "the whole result"


def value_at(result, path: tuple):
    """The value at a key path (None where it does not exist)."""
    for part in path:
        if isinstance(part, int) and isinstance(result, list) and part < len(result):
            result = result[part]
        elif isinstance(part, str) and isinstance(result, dict):
            result = result.get(part)
        else:
            return None
    return result


def main(argv=None) -> int:
    p = Parser(prog=PROG, description="Rerun a run from its result.json and say whether the new result is identical.")
    p.add_argument("record", help="a result.json written by testbed.route or testbed.sweep")
    p.add_argument("--out", default=None, help="folder for the new run (default: a new folder under runs/)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    args = p.parse_args(argv)
    try:
        old = read_record(Path(args.record))
        spec = RunSpec.from_record(old["spec"])
        route = spec.routes()[0]
        agent = spec.make_agent()
        detector = spec.make_detector()
        config = spec.sim_config()
        stamp = time.strftime("%Y%m%d-%H%M%S")
        out = writable_dir(Path(args.out) if args.out else Path("runs") / f"rerun-{stamp}-{run_name(spec, agent.name)}")
    except (ValueError, UsageError, PluginLoadError, FileNotFoundError) as e:
        return fail(PROG, str(e))
    for line in changed_files(old.get("learned_files", {})):
        print(f"{PROG}: note: {line}: the rerun loads the file here, so it will likely differ", file=sys.stderr)
    from testbed.route import write_run

    log = run_route(
        agent, route, spec.seed, config=config, progress=not args.no_progress, detector=detector, agent_timeout=spec.agent_timeout, spec=spec.record(route.name)
    )
    write_run(out, log)
    new = json.loads((out / "result.json").read_text())  # as written, so numbers compare as JSON, not numpy scalars
    if new["status"] == "interrupted":
        print(f"{PROG}: interrupted at frame {new['frames']}; nothing compared", file=sys.stderr)
        return 130
    added = [k for k in new if k not in old]
    if added:  # a newer version records more; every number the record holds must still come out the same
        print(f"{PROG}: note: the new result also has {', '.join(added)}, which the record predates; those are not compared", file=sys.stderr)
    key = first_difference(without_wall_clock(old), without_wall_clock(new))
    r = new
    print(
        f"{r['agent']} on {r['route']} seed {r['seed']}: DS {r['driving_score']:.2f}, R {r['route_completion']:.2f}, "
        f"{r['frames']} frames, status {r['status']}; wrote {out}"
    )
    if key is None:
        print(f"identical to {args.record} (every key but wall-clock and provenance)")
        return 0
    print(f"differs from {args.record}: first at {key_name(key)} (recorded {value_at(old, key)!r:.200}, now {value_at(new, key)!r:.200})")
    return 1


if __name__ == "__main__":
    sys.exit(main())
