"""`python -m reports.publish SOURCE results/STUDY --planned N`: a sweep folder (or a detection evaluation folder) as a
published study: its result.json files (no traces, videos or PNGs), its tables (Markdown and CSV, made again over all its runs), and a manifest.json
saying how it was made (the commands, the commit, the learned files' digests, the dates, the wall time, the machines).
A partial study may be published too (`--planned` says how many runs it is meant to have; the render shows n)."""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from reports.io import atomic_write_json, atomic_write_text, leaves_on_one_line

PROG = "python -m reports.publish"
SWEEP_LOG = "sweep_log.jsonl"  # testbed.sweep appends one line per invocation
MANIFEST = "manifest.json"
RUNS = "runs"


class PublishError(Exception):
    """A folder that cannot be published as one study (one line)."""


def read_runs(source: Path) -> list[tuple[str, dict]]:
    """(run folder relative to `source`, result) for every complete result.json under `source`, in path order."""
    runs = []
    for path in sorted(source.glob("**/result.json")):
        try:
            runs.append((path.parent.relative_to(source).as_posix(), json.loads(path.read_text())))
        except ValueError:
            continue  # an interrupted write: not a finished run
    return runs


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
    started (testbed.record.provenance; taken now when not given), so that files edited while it ran do not count."""
    from testbed.record import provenance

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


def publish_evaluation(source: Path, dest: Path) -> dict:
    """Copy an offline evaluation's manifest, metrics and tables (its *.json, *.md and *.csv, no figures) into `dest`."""
    info = json.loads((source / MANIFEST).read_text())
    for old in dest.glob("*"):
        if old.is_file() and old.suffix in (".md", ".csv", ".json"):
            old.unlink()
    for f in sorted([*source.glob("*.json"), *source.glob("*.md"), *source.glob("*.csv")]):
        atomic_write_text(dest / f.name, f.read_text())
    return info


def write_study_tables(results: list[dict], dest: Path) -> None:
    """The study's tables over all its runs (a sweep folder's own tables cover its last invocation only): the
    leaderboard where the plain runs span several routes, the attack tables and the paper's comparison where they
    hold attacks, a with/without table per fallback."""
    from reports.leaderboard import write_leaderboard
    from reports.paper import write_paper_comparison
    from reports.sweep import write_gate_table, write_tables

    plain = [r for r in results if r.get("fallback", "none") == "none"]
    if len({r["route"] for r in plain}) > 1:
        write_leaderboard(plain, dest)
    if any(r["attack"]["name"] != "none" for r in plain):
        write_tables(plain, dest)
        if any(r["agent"] in ("fuser", "safety") for r in plain):
            write_paper_comparison(plain, dest)
    for fallback in sorted({r.get("fallback", "none") for r in results} - {"none"}):
        write_gate_table(results, fallback, dest)


def read_log(log: Path) -> list[dict]:
    """A sweep log's invocations, one JSON object a line (none where there is no log)."""
    return [json.loads(line) for line in log.read_text().splitlines() if line.strip()] if log.is_file() else []


def study_invocations(kept: Path, new: Path) -> list[dict]:
    """The study's invocations so far (its own copy of the log) and the sweep folder's not already among them, so a
    study resumed in a fresh folder keeps its earlier commands and wall time, and one published twice counts once."""
    invocations = read_log(kept)
    seen = {(i.get("command"), i.get("started")) for i in invocations}
    return invocations + [i for i in read_log(new) if (i.get("command"), i.get("started")) not in seen]


def publish(source: Path, dest: Path, planned: int, command: str | None = None) -> dict:
    """Copy `source`'s results and tables into `dest` (replacing what it held) and write its manifest; returns the manifest.
    An offline evaluation's folder (a manifest.json and no result.json) is copied as it is."""
    if source.resolve() == dest.resolve():
        raise PublishError(f"{source} is the study folder itself: publish a sweep folder into it")
    runs = read_runs(source)
    if not runs and (source / MANIFEST).is_file():
        return publish_evaluation(source, dest)
    if not runs:
        raise PublishError(f"{source} holds no finished run (result.json) and no evaluation's manifest.json")
    results = [r for _, r in runs]
    invocations = study_invocations(dest / SWEEP_LOG, source / SWEEP_LOG)
    logged = list(invocations)
    if command and not any(i.get("command") == command for i in invocations):  # e.g. a sweep still running, which logs when it ends
        invocations.append({"command": command, "note": "given to reports.publish"})
    info = manifest(results, invocations=invocations, planned=planned, study=dest.name)
    if (dest / RUNS).is_dir():
        shutil.rmtree(dest / RUNS)
    for old in dest.glob("*"):
        if old.is_file() and old.suffix in (".md", ".csv", ".json"):
            old.unlink()
    for rel, r in runs:  # the same results, an innermost list or object a line (results/ stays small)
        atomic_write_text(dest / RUNS / rel / "result.json", leaves_on_one_line(r))
    if logged:
        atomic_write_text(dest / SWEEP_LOG, "".join(json.dumps(i) + "\n" for i in logged))
    write_study_tables(results, dest)
    atomic_write_json(dest / MANIFEST, info)
    return info


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description="Publish a sweep folder as a study under results/.")
    p.add_argument("source", help="the sweep folder, e.g. runs/sweep_paper")
    p.add_argument("dest", help="the study folder, e.g. results/paper")
    p.add_argument("--planned", type=int, required=True, help="how many runs the study is meant to have (a partial one shows k of N)")
    p.add_argument("--command", default=None, help="the command that makes the study, where the sweep's log does not hold it yet")
    args = p.parse_args(argv)
    try:
        if not Path(args.source).is_dir():
            raise PublishError(f"{args.source} is not a folder")
        if args.planned < 1:
            raise PublishError(f"--planned must be >= 1, got {args.planned}")
        info = publish(Path(args.source), Path(args.dest), args.planned, args.command)
    except PublishError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    print(f"published {info['runs']} of {info['planned_runs']} runs into {args.dest} (commits {', '.join(c[:7] for c in info['commits'])})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
