"""`python -m detectors.false_alarms RUN_DIR [RUN_DIR ...]`: the gate's false alarms on unattacked drives.

Each run folder is an unattacked drive with a detector watching (`testbed.route --detector ad2`, no fallback, so
an alarm cannot change the drive); its trace holds the detector's attack probability per frame. The gate's alarm
rule (gate.rule: a frame is suspect at THRESHOLD, CONFIRM suspect frames among the last WINDOW raise an alarm)
is applied to it, and the alarm onsets are counted per driven km, per run and in all. This is how false alarms are
measured under benign variation the detector never saw, e.g. the held-out lighting (`--lighting dusk`). A watched
run's result.json holds the same count under `watch`, so a published study (no traces) keeps it.
"""

from __future__ import annotations

import json
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.cli import Parser, UsageError, fail
from gate.rule import GATE_RULE
from sim.alarms import onset_rows

PROG = "python -m detectors.false_alarms"


@dataclass(frozen=True)
class Run:
    """One unattacked, watched run folder as read and checked: its result.json and its trace's attack probability."""

    folder: Path
    result: dict
    attack_p: np.ndarray


def run_false_alarms(result: dict, attack_p: np.ndarray) -> dict:
    """One unattacked run's driven km and the gate's alarm onsets on it (the rule a watched run's result.json applies
    to the same frames)."""
    km = result["route_completion"] / 100.0 * result["route_length_m"] / 1000.0
    alarmed = GATE_RULE.alarmed(attack_p)
    return {"route": result["route"], "seed": result["seed"], "km": round(km, 3), "onsets": len(onset_rows(alarmed)), "alarmed_frames": int(alarmed.sum())}


def is_number(value) -> bool:
    """A JSON number (not a bool), finite."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and np.isfinite(value)


RESULT_KEYS = {  # what the count reads of a result.json: what each must be, and the check
    "route": ("a route name", lambda v: isinstance(v, str)),
    "seed": ("an integer", lambda v: isinstance(v, int) and not isinstance(v, bool)),
    "route_completion": ("a percentage", lambda v: is_number(v) and 0 <= v <= 100),
    "route_length_m": ("a length in m", lambda v: is_number(v) and v > 0),
}


def checked_result(result, folder: Path) -> dict:
    """result.json of an unattacked run without a fallback, with the keys the count reads of the types it needs;
    UsageError naming the first problem."""
    if not isinstance(result, dict):
        raise UsageError(f"{folder}/result.json is not a run's result (a JSON object), got {type(result).__name__}")
    for key, (want, ok) in RESULT_KEYS.items():
        if key not in result or not ok(result[key]):
            raise UsageError(f"{folder}/result.json has no valid {key!r} ({want}), got {result.get(key)!r:.60}")
    attack, spec = result.get("attack", {}), result.get("spec", {})
    if not isinstance(attack, dict) or not isinstance(spec, dict):
        raise UsageError(f"{folder}/result.json's 'attack' and 'spec' must be JSON objects")
    if attack.get("name", "none") != "none":
        raise UsageError(f"{folder} is an attacked run; false alarms are counted on unattacked drives")
    if result.get("fallback", "none") != "none":
        raise UsageError(f"{folder} was gated (fallback {result['fallback']}): its alarms changed the drive; watch without a fallback")
    return result


def checked_attack_p(trace: dict, folder: Path) -> np.ndarray:
    """The trace's attack probability per frame: one float per row (NaN where the detector never saw the frame),
    each in 0..1; UsageError naming the first problem."""
    if "attack_p" not in trace:
        raise UsageError(f"{folder} has no detector's attack probability in its trace: drive it with --detector")
    p = trace["attack_p"]
    if p.ndim != 1 or p.dtype.kind != "f":
        raise UsageError(f"{folder}/trace.npz's attack_p must be one float per frame, got {p.dtype} of shape {p.shape}")
    if "frame" in trace and len(trace["frame"]) != len(p):
        raise UsageError(f"{folder}/trace.npz's attack_p has {len(p)} values for {len(trace['frame'])} frames")
    seen = p[~np.isnan(p)]
    if not ((seen >= 0) & (seen <= 1)).all():
        raise UsageError(f"{folder}/trace.npz's attack_p holds values outside 0..1 (a probability per frame)")
    return p


def read_trace(path: Path) -> dict[str, np.ndarray]:
    """The trace.npz columns the count reads (attack_p and frame); ValueError or OSError if it is no trace."""
    z = np.load(path, allow_pickle=False)
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise ValueError("trace.npz is a single array, not a trace")
    with z:
        return {k: z[k] for k in z.files if k in ("attack_p", "frame")}


def read_run(folder: Path) -> Run:
    """A run folder's result.json and trace.npz, checked (UsageError with one line on any problem)."""
    try:
        result = json.loads((folder / "result.json").read_text())
        trace = read_trace(folder / "trace.npz")
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        reason = str(e).splitlines()[0][:120] if str(e) else type(e).__name__
        raise UsageError(f"{folder} is not a finished run folder ({reason})") from None
    return Run(folder, checked_result(result, folder), checked_attack_p(trace, folder))


def read_runs(folders: list[Path]) -> list[Run]:
    """Every folder read and checked, once each: a run given twice (the same result.json, under any path or link)
    would count its km and alarms twice."""
    runs, seen = [], {}
    for folder in folders:
        run = read_run(folder)
        st = (folder / "result.json").stat()
        if (st.st_dev, st.st_ino) in seen:
            raise UsageError(f"{folder} is the run {seen[st.st_dev, st.st_ino]} again ({folder.resolve()}): each run counts once")
        seen[st.st_dev, st.st_ino] = folder
        runs.append(run)
    return runs


def main(argv=None) -> int:
    from reports.tables import markdown_table

    p = Parser(prog=PROG, description="The gate's false-alarm onsets per km on unattacked drives with a detector watching.")
    p.add_argument("runs", nargs="+", help="run folders (result.json and trace.npz with attack_p)")
    args = p.parse_args(argv)
    try:
        runs = read_runs([Path(f) for f in args.runs])
    except UsageError as e:
        return fail(PROG, str(e))
    rows = [{**run_false_alarms(r.result, r.attack_p), "lighting": r.result.get("spec", {}).get("lighting", "noon")} for r in runs]
    km, n = sum(r["km"] for r in rows), sum(r["onsets"] for r in rows)
    table = [{k: str(v) for k, v in r.items()} for r in rows]
    print(markdown_table(table, list(table[0])))
    rule = GATE_RULE
    print(f"\n{n} alarm onsets over {km:.2f} km: {n / max(km, 1e-9):.3f} per km (the gate's rule: {rule.confirm} of {rule.window} at {rule.threshold})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
