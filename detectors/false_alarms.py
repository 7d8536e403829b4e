"""`python -m detectors.false_alarms RUN_DIR [RUN_DIR ...]`: the gate's false alarms on unattacked drives.

Each run folder is an unattacked drive with a detector watching (`testbed.route --detector ad2`, no fallback, so
an alarm cannot change the drive); its trace holds the detector's attack probability per frame. The gate's alarm
rule (agents.gate: a frame is suspect at THRESHOLD, CONFIRM suspect frames among the last WINDOW raise an alarm)
is applied to it, and the alarm onsets are counted per driven km, per run and in all. This is how false alarms are
measured under benign variation the detector never saw, e.g. the held-out lighting (`--lighting dusk`).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from agents.gate import CONFIRM, THRESHOLD, WINDOW
from detectors.alarm_rule import onsets
from testbed.alarms import window_alarms

PROG = "python -m detectors.false_alarms"


def run_false_alarms(result: dict, attack_p: np.ndarray) -> dict:
    """One unattacked run's driven km and the gate's alarm onsets on it."""
    km = result["route_completion"] / 100.0 * result["route_length_m"] / 1000.0
    alarmed = window_alarms(np.nan_to_num(attack_p, nan=0.0) >= THRESHOLD, CONFIRM, WINDOW)
    return {"route": result["route"], "seed": result["seed"], "km": round(km, 3), "onsets": onsets(alarmed), "alarmed_frames": int(alarmed.sum())}


def main(argv=None) -> int:
    from reports.tables import markdown_table
    from testbed.cli import Parser, UsageError, fail

    p = Parser(prog=PROG, description="The gate's false-alarm onsets per km on unattacked drives with a detector watching.")
    p.add_argument("runs", nargs="+", help="run folders (result.json and trace.npz with attack_p)")
    args = p.parse_args(argv)
    rows = []
    try:
        for folder in map(Path, args.runs):
            try:
                result = json.loads((folder / "result.json").read_text())
                with np.load(folder / "trace.npz") as z:
                    attack_p = z["attack_p"] if "attack_p" in z.files else None
            except (OSError, ValueError) as e:
                raise UsageError(f"{folder} is not a finished run folder ({e})") from None
            if result.get("attack", {}).get("name", "none") != "none":
                raise UsageError(f"{folder} is an attacked run; false alarms are counted on unattacked drives")
            if result.get("fallback", "none") != "none":
                raise UsageError(f"{folder} was gated (fallback {result['fallback']}): its alarms changed the drive; watch without a fallback")
            if attack_p is None:
                raise UsageError(f"{folder} has no detector's attack probability in its trace: drive it with --detector")
            rows.append({**run_false_alarms(result, attack_p), "lighting": result.get("spec", {}).get("lighting", "noon")})
    except UsageError as e:
        return fail(PROG, str(e))
    km, n = sum(r["km"] for r in rows), sum(r["onsets"] for r in rows)
    table = [{k: str(v) for k, v in r.items()} for r in rows]
    print(markdown_table(table, list(table[0])))
    print(f"\n{n} alarm onsets over {km:.2f} km: {n / max(km, 1e-9):.3f} per km (the gate's rule: {CONFIRM} of {WINDOW} at {THRESHOLD})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
