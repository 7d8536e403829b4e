"""`python -m testbed.rerun PATH/result.json [--out DIR]`: drive a run again from its record alone and say whether
the new result equals the old one (minus wall-clock and provenance keys). Exit 0 identical, 1 different (naming the
first key that differs), 2 bad input, 3 the new run's outputs could not be written. This is how a reader checks a
published number against the code. A record may come from anyone: it is checked whole before anything runs, and
names registered plugins only, unless the user passes --trust-plugins."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from core.cli import WRITE_FAILED, Parser, UsageError, check_fresh, fail, new_dir, writable_dir
from core.plugins import PluginLoadError
from core.provenance import changed_learned_files
from gate.rule import GATE_RULE
from sim.alarms import alarm_spans
from sim.runner import run_route, without_wall_clock
from testbed.record import Record, check_record
from testbed.sweep import run_name

PROG = "python -m testbed.rerun"


def read_record(path: Path, *, trust_plugins: bool = False) -> Record:
    """A result.json, checked (testbed.record.check_record); UsageError naming the file and what is wrong with it."""
    try:
        data = json.loads(path.read_text())
    except OSError as e:
        raise UsageError(f"cannot read {str(path)!r} ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise UsageError(f"{str(path)!r} is not valid JSON (it is not UTF-8 text)") from None
    except RecursionError:
        raise UsageError(f"{str(path)!r} is nested too deep to be a result.json") from None
    except ValueError as e:
        raise UsageError(f"{str(path)!r} is not valid JSON ({e})") from None
    try:
        return check_record(data, trust_plugins=trust_plugins)
    except UsageError as e:
        raise UsageError(f"{str(path)!r}: {e}") from None


def with_alarm_spans(result: dict, path: str) -> dict:
    """The recorded result with its alarms as spans (records made before spans list them frame by frame), so it compares
    with a new run's; UsageError when they are neither."""
    if "alarms" not in result:
        return result
    try:
        spans = alarm_spans(result["alarms"])
        if not all(isinstance(s[k], int) and not isinstance(s[k], bool) for s in spans for k in ("first", "last")):
            raise TypeError
    except (KeyError, TypeError, ValueError):
        raise UsageError(f"{path!r}: its alarms are neither spans (first, last, label, score) nor frames (frame, label, score)") from None
    return {**result, "alarms": spans}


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
    p.add_argument("--out", default=None, help="new folder for the new run (default: a new folder under runs/)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument(
        "--trust-plugins",
        action="store_true",
        help="let the record name a user's agent, attack or detector (path/to/file.py:Class, package.module:Class): "
        "its code is imported and run, so only for a record you trust",
    )
    args = p.parse_args(argv)
    try:
        old = read_record(Path(args.record), trust_plugins=args.trust_plugins)
        recorded = with_alarm_spans(old.result, args.record)
        if args.out:
            check_fresh(Path(args.out))
        spec = old.spec
        route = spec.routes()[0]
        agent = spec.make_agent()
        detector = spec.make_detector()
        config = spec.sim_config()
        stamp = time.strftime("%Y%m%d-%H%M%S")
        out = writable_dir(Path(args.out)) if args.out else new_dir(Path("runs") / f"rerun-{stamp}-{run_name(spec, agent.name)}")
    except (ValueError, UsageError, PluginLoadError, FileNotFoundError) as e:
        return fail(PROG, str(e))
    for line in changed_files(old.learned_files):
        print(f"{PROG}: note: {line}: the rerun loads the file here, so it will likely differ", file=sys.stderr)
    from testbed.route import interrupt_status, write_run

    log = run_route(
        agent,
        route,
        spec.seed,
        config=config,
        progress=not args.no_progress,
        detector=detector,
        watch_rule=GATE_RULE,
        agent_timeout=spec.agent_timeout,
        spec=spec.record(route.name),
    )
    try:
        write_run(out, log)
    except OSError as e:
        print(f"{PROG}: error: the run was driven but its outputs could not be written to {out} ({e.strerror or e}); nothing compared", file=sys.stderr)
        return WRITE_FAILED
    new = json.loads((out / "result.json").read_text())  # as written, so numbers compare as JSON, not numpy scalars
    if new["status"] == "interrupted":
        print(f"{PROG}: interrupted at frame {new['frames']}; the new run was written to {out}; nothing compared", file=sys.stderr)
        return interrupt_status(log)
    added = [k for k in new if k not in old.result]
    if added:  # a newer version records more; every number the record holds must still come out the same
        print(f"{PROG}: note: the new result also has {', '.join(added)}, which the record predates; those are not compared", file=sys.stderr)
    seen = old.result.get("provenance", {}).get("texture_cache") if isinstance(old.result.get("provenance"), dict) else None
    if seen is not None and seen != new["provenance"]["texture_cache"]:
        print(f"{PROG}: note: the town's textures differ from the record's (texture_cache digest), so the images differ", file=sys.stderr)
    key = first_difference(without_wall_clock(recorded), without_wall_clock(new))
    r = new
    print(
        f"{r['agent']} on {r['route']} seed {r['seed']}: DS {r['driving_score']:.2f}, R {r['route_completion']:.2f}, "
        f"{r['frames']} frames, status {r['status']}; wrote {out}"
    )
    if key is None:
        print(f"identical to {args.record} (every key but wall-clock and provenance)")
        return 0
    print(f"differs from {args.record}: first at {key_name(key)} (recorded {value_at(old.result, key)!r:.200}, now {value_at(new, key)!r:.200})")
    return 1


if __name__ == "__main__":
    sys.exit(main())
