"""`python -m reports.publish SOURCE results/STUDY --planned N`: a sweep folder (or a detection evaluation folder) as a
published study: its result.json files (no traces, videos or PNGs), its tables (Markdown and CSV, made again over all its runs: the
benign-shift table for runs under other light than noon), and a manifest.json
saying how it was made (the commands, the commit, the learned files' digests, the dates, the wall time, the machines).
A partial study may be published too (`--planned` says how many runs it is meant to have; the render shows n).

Everything a study is made from is read and checked first (every result.json, the sweep logs, an evaluation's
files); the new study is then made in a folder beside the old one and swapped in, so a bad input or a failed write
leaves the published study as it was."""

from __future__ import annotations

import json
import os
import shutil
import sys
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from core.cli import Parser, UsageError, fail, writable_dir
from core.io import atomic_write_json, atomic_write_text, leaves_on_one_line
from core.result_schema import LOG_LINE, OBJECT, PUBLISHED, STUDY_MANIFEST, check

PROG = "python -m reports.publish"
SWEEP_LOG = "sweep_log.jsonl"  # testbed.sweep appends one line per invocation
MANIFEST = "manifest.json"
RUNS = "runs"
REMADE = (".md", ".csv", ".json")  # a study's own files a publish makes anew (its tables, manifest and metrics)


class PublishError(UsageError):
    """A folder that cannot be published, or read, as one study (one line)."""


def read_text(path: Path) -> str:
    """A file's text; PublishError naming it when it cannot be read."""
    try:
        return path.read_text()
    except UnicodeDecodeError:
        raise PublishError(f"{path} is not UTF-8 text") from None
    except OSError as e:
        raise PublishError(f"cannot read {path} ({e.strerror or e})") from None


def parse_json(text: str, path: Path, schema: dict, line: int | None = None):
    """`text` (the file `path`, or one of its lines) as JSON checked against `schema` (one of core.result_schema's);
    PublishError naming the file."""
    at = f"{path}" if line is None else f"{path}, line {line}"
    try:
        value = json.loads(text)
    except (ValueError, RecursionError) as e:
        raise PublishError(f"{at} is not valid JSON ({e})") from None
    check(value, schema, at, PublishError)
    return value


def read_json(path: Path, schema: dict):
    """A JSON file's value, checked against `schema`; PublishError naming the file."""
    return parse_json(read_text(path), path, schema)


def read_manifest(path: Path) -> dict:
    """A study's (or an offline evaluation's) manifest.json, checked for what the reports read of it."""
    return read_json(path, STUDY_MANIFEST)


def read_log(log: Path) -> list[dict]:
    """A sweep log's invocations, one JSON object a line (none where there is no log); PublishError naming a bad line."""
    if not log.exists():
        return []
    lines = read_text(log).splitlines()
    return [parse_json(line, log, LOG_LINE, n) for n, line in enumerate(lines, 1) if line.strip()]


@dataclass(frozen=True)
class Run:
    """A finished run: its folder relative to the sweep's (or the study's) and its result.json, checked."""

    folder: str
    result: dict


def read_runs(source: Path) -> list[Run]:
    """Every result.json under `source`, in path order, checked; PublishError naming the first that is unreadable or
    malformed (a run writes its result.json whole and last, so a broken one is damage, not a run in progress)."""
    runs = []
    for path in sorted(source.glob("**/result.json")):
        if not path.is_file():
            raise PublishError(f"{path} is not a file")
        r = parse_json(read_text(path), path, PUBLISHED)
        runs.append(Run(path.parent.relative_to(source).as_posix(), r))
    return runs


@dataclass(frozen=True)
class Source:
    """A folder to publish, read whole and checked: a sweep's runs and log, or an offline evaluation's files."""

    runs: tuple[Run, ...]
    log: tuple[dict, ...]
    evaluation: dict[str, str]  # an offline evaluation's manifest, metrics and tables: file name -> text


def read_source(source: Path) -> Source:
    """The sweep (or offline evaluation) in `source`, every file of it the study takes read and checked."""
    if not source.is_dir():
        raise PublishError(f"{source} is not a folder")
    runs = read_runs(source)
    if runs:
        return Source(tuple(runs), tuple(read_log(source / SWEEP_LOG)), {})
    if not (source / MANIFEST).is_file():
        raise PublishError(f"{source} holds no finished run (result.json) and no evaluation's manifest.json")
    read_manifest(source / MANIFEST)
    files = {f.name: read_text(f) for f in sorted(source.iterdir()) if f.suffix in REMADE and f.is_file()}
    for name, text in files.items():
        if name.endswith(".json"):
            parse_json(text, source / name, OBJECT)
    return Source((), (), files)


def one_set_of_learned_files(results: list[dict]) -> dict[str, str]:
    """The learned files every run of a study loaded; PublishError if two runs loaded different bytes under one name."""
    files: dict[str, str] = {}
    for r in results:
        for name, digest in r.get("learned_files", {}).items():
            if files.setdefault(name, digest) != digest:
                raise PublishError(
                    f"runs of the study loaded two versions of {name} ({files[name][:12]}... and {digest[:12]}...): "
                    "a study is made with one set of learned files"
                )
    return dict(sorted(files.items()))


def manifest(results: list[dict], *, invocations: list[dict], planned: int, study: str) -> dict:
    """How a study was made, from its runs' records and the sweep's log of invocations."""
    prov = [r.get("provenance", {}) for r in results]
    machines = {json.dumps({k: p.get(k) for k in ("cpu", "python", "platform", "requirements_sha256", "packages")}, sort_keys=True) for p in prov}
    dates = sorted(p["date"] for p in prov if p.get("date"))
    return {
        "study": study,
        "runs": len(results),
        "planned_runs": planned,
        "commands": list(dict.fromkeys(i["command"] for i in invocations if i.get("command"))),
        "commits": sorted({p.get("commit") or "none" for p in prov}),
        "dirty": any(p.get("dirty") for p in prov),
        "learned_files": one_set_of_learned_files(results),
        "first_run": dates[0] if dates else None,
        "last_run": dates[-1] if dates else None,
        "wall_seconds": round(sum(i["wall_seconds"] for i in invocations if "wall_seconds" in i), 1),  # of the sweep invocations that ended
        "run_seconds": round(sum(r.get("wall_seconds", 0.0) for r in results), 1),  # the runs' own wall time, summed over workers
        "machines": [json.loads(m) for m in sorted(machines)],
    }


def evaluation_manifest(*, study: str, command: str, learned_files: dict[str, str], wall_seconds: float, inputs: dict, prov: dict | None = None) -> dict:
    """The manifest of a study made by one offline command (e.g. the detection evaluation), in the keys of a sweep's,
    with `inputs` saying what it read (e.g. the datasets' meta) and `prov` the code and machine as the command
    started (core.provenance.provenance; taken now when not given), so that files edited while it ran do not count."""
    from core.provenance import provenance

    prov = prov or provenance()
    return {
        "study": study,
        "runs": 1,
        "planned_runs": 1,
        "commands": [command],
        "commits": [prov.get("commit") or "none"],
        "dirty": bool(prov.get("dirty")),
        "learned_files": dict(sorted(learned_files.items())),
        "first_run": prov["date"],
        "last_run": prov["date"],
        "wall_seconds": round(wall_seconds, 1),
        "machines": [{k: prov.get(k) for k in ("cpu", "python", "platform", "requirements_sha256", "packages")}],
        "inputs": inputs,
    }


def write_study_tables(results: list[dict], dest: Path) -> None:
    """The study's tables over all its runs (a sweep folder's own tables cover its last invocation only): the
    benign-shift table where unattacked runs drove under another light than noon, else the leaderboard where the plain
    runs span several routes, the attack tables and the paper's comparison where they hold attacks (the comparison
    where some ran in the paper's light), a with/without table per fallback."""
    from reports.benign import BASE, benign_runs, lighting_of, write_benign
    from reports.leaderboard import write_leaderboard
    from reports.paper import write_paper_comparison
    from reports.sweep import write_gate_table, write_tables

    plain = [r for r in results if r.get("fallback", "none") == "none"]
    if any(lighting_of(r) != BASE for r in benign_runs(plain)):  # a leaderboard would pool the lights
        write_benign(plain, dest)
    elif len({r["route"] for r in plain}) > 1:
        write_leaderboard(plain, dest)
    if any(r["attack"]["name"] != "none" for r in plain):
        write_tables(plain, dest)
        if any(r["agent"] in ("fuser", "safety") for r in plain):
            write_paper_comparison(plain, dest)
    for fallback in sorted({r.get("fallback", "none") for r in results} - {"none"}):
        write_gate_table(results, fallback, dest)


def study_invocations(kept: list[dict], new: list[dict]) -> list[dict]:
    """The study's invocations so far (its own copy of the log) and the sweep folder's not already among them, so a
    study resumed in a fresh folder keeps its earlier commands and wall time, and one published twice counts once."""
    seen = {(i.get("command"), i.get("started")) for i in kept}
    return kept + [i for i in new if (i.get("command"), i.get("started")) not in seen]


def check_apart(source: Path, dest: Path) -> None:
    """PublishError unless the sweep folder and the study folder are two folders, neither inside the other (a study
    published inside its sweep would be read back as runs of its own)."""
    s, d = source.resolve(), dest.resolve()
    if s == d:
        raise PublishError(f"{source} is the study folder itself: publish a sweep folder into it")
    if d.is_relative_to(s):
        raise PublishError(f"{dest} lies inside {source}: publish the study outside the folder it is made from")
    if s.is_relative_to(d):
        raise PublishError(f"{source} lies inside the study {dest}: publish a sweep folder from outside the study")


def check_destination(dest: Path) -> None:
    """PublishError (or UsageError) unless `dest` can take the study: a new folder, an empty one or a study (it holds
    a manifest.json), in a writable folder."""
    if dest.exists() and not dest.is_dir():
        raise PublishError(f"{dest} is not a folder")
    if dest.is_dir() and any(dest.iterdir()) and not (dest / MANIFEST).is_file():
        raise PublishError(f"{dest} holds files but no {MANIFEST}: it is no study; publish into a new or an empty folder")
    writable_dir(dest.parent)
    if dest.is_dir():
        writable_dir(dest)


def carried_over(old: Path, made: set[str]) -> bool:
    """Whether a publish keeps an entry of the old study as it is: not its runs, its tables, manifest and metrics,
    nor a file the publish makes."""
    return old.name != RUNS and old.name not in made and not (old.is_file() and old.suffix in REMADE)


def copy_entry(old: Path, new: Path) -> None:
    """Copy a file, link or folder as it is."""
    if old.is_dir() and not old.is_symlink():
        shutil.copytree(old, new, symlinks=True)
    else:
        shutil.copy2(old, new, follow_symlinks=False)


def replace_study(dest: Path, make: Callable[[Path], None], made: set[str]) -> None:
    """Make the study anew in a folder beside `dest` (`make` writes its files; the old study's other files are
    copied over) and swap it in: rename the old aside, the new in, then delete the old. On any failure before the
    swap the old study stays as it was."""
    tag = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
    new, aside = dest.with_name(f".{dest.name}.new-{tag}"), dest.with_name(f".{dest.name}.old-{tag}")
    new.mkdir()
    try:
        if dest.is_dir():
            shutil.copymode(dest, new)
            for old in sorted(dest.iterdir()):
                if carried_over(old, made):
                    copy_entry(old, new / old.name)
        make(new)
        if not dest.exists():
            os.rename(new, dest)
            return
        os.rename(dest, aside)
        try:
            os.rename(new, dest)
        except OSError:
            os.rename(aside, dest)
            raise
    finally:
        shutil.rmtree(new, ignore_errors=True)
    shutil.rmtree(aside, ignore_errors=True)
    if aside.exists():  # published; only the old copy could not all be deleted
        print(f"{PROG}: warning: the old study is left at {aside}: delete it by hand", file=sys.stderr)


def publish(source: Path, dest: Path, planned: int, command: str | None = None) -> dict:
    """Copy `source`'s results and tables into `dest` (replacing what it held) and write its manifest; returns the
    manifest. An offline evaluation's folder (a manifest.json and no result.json) is copied as it is (its *.json,
    *.md and *.csv, no figures). Everything is read and checked before the study is touched."""
    check_apart(source, dest)
    src = read_source(source)
    check_destination(dest)
    dest = dest.resolve()  # its own name and folder, whatever the path given ("." or "x/..")
    if not src.runs:

        def copy_evaluation(new: Path) -> None:
            for name, text in src.evaluation.items():
                atomic_write_text(new / name, text)

        replace_study(dest, copy_evaluation, set(src.evaluation))
        return json.loads(src.evaluation[MANIFEST])
    results = [run.result for run in src.runs]
    logged = study_invocations(read_log(dest / SWEEP_LOG), list(src.log))
    invocations = list(logged)
    if command and not any(i.get("command") == command for i in invocations):  # e.g. a sweep still running, which logs when it ends
        invocations.append({"command": command, "note": "given to reports.publish"})
    info = manifest(results, invocations=invocations, planned=planned, study=dest.name)

    def make(new: Path) -> None:
        for run in src.runs:  # the same results, an innermost list or object a line (results/ stays small)
            atomic_write_text(new / RUNS / run.folder / "result.json", leaves_on_one_line(run.result))
        if logged:
            atomic_write_text(new / SWEEP_LOG, "".join(json.dumps(i) + "\n" for i in logged))
        write_study_tables(results, new)
        atomic_write_json(new / MANIFEST, info)

    replace_study(dest, make, {SWEEP_LOG} if logged else set())
    return info


def main(argv=None) -> int:
    """The command line: one line and exit status 2 on bad input, the published study untouched."""
    p = Parser(prog=PROG, description="Publish a sweep folder as a study under results/.")
    p.add_argument("source", help="the sweep folder, e.g. runs/sweep_paper")
    p.add_argument("dest", help="the study folder, e.g. results/paper")
    p.add_argument("--planned", type=int, required=True, help="how many runs the study is meant to have (a partial one shows k of N)")
    p.add_argument("--command", default=None, help="the command that makes the study, where the sweep's log does not hold it yet")
    args = p.parse_args(argv)
    if args.planned < 1:
        return fail(PROG, f"--planned must be >= 1, got {args.planned}")
    try:
        info = publish(Path(args.source), Path(args.dest), args.planned, args.command)
    except UsageError as e:
        return fail(PROG, str(e))
    except OSError as e:
        return fail(PROG, f"could not write the study {args.dest} ({e.strerror or e}); what was published there is as it was")
    print(f"published {info['runs']} of {info['planned_runs']} runs into {args.dest} (commits {', '.join(c[:7] for c in info['commits'])})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
