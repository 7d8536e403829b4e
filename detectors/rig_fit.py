"""Fit the rig consistency check (detectors.rig) on benign training-town pairs, and measure it on their validation
episodes: `python -m detectors.rig_fit --data A,B,C` writes detectors/rig.json and prints, per tampering family,
the share of validation frames it flags beside the share of benign ones.

The fit sees benign frames only: every training pair (each folder's last episode is kept for validation) and a
copy of each with the camera-gain and noise jitter of detectors.train. The held-out light is refused, as in
training, so that the false alarms it measures stay unseen.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from core.cli import Parser, UsageError, fail
from core.io import atomic_write_json
from detectors.open_set import FAMILIES, moving_pairs, tamper_samples
from detectors.rig import CHECK_FILE, FIT_COMMAND, QUANTILE, RigCheck, features
from detectors.samples import CLEAN, Samples
from detectors.train import jitter, read_training_folders
from reports.tables import markdown_table

JITTER_SEED = 11
DEFAULT_DATA = "data/detect_train,data/detect_train_morning,data/detect_train_overcast"  # noon, morning, overcast


def batched_features(prev: np.ndarray, cur: np.ndarray, desc: str, batch: int = 64) -> np.ndarray:
    """`features` over many pairs, with a progress bar."""
    return np.concatenate([features(prev[i : i + batch], cur[i : i + batch]) for i in tqdm(range(0, len(cur), batch), desc=desc, unit="batch", leave=False)])


def sample_features(s: Samples, batch: int = 64) -> np.ndarray:
    """Features of every sample of `s` (t-1 and t as the sample combines them)."""
    out = []
    for i in tqdm(range(0, len(s), batch), desc="validation samples", unit="batch", leave=False):
        out.append(features(*s.frames(np.arange(i, min(i + batch, len(s))))))
    return np.concatenate(out)


def validation_rows(s: Samples, flagged: np.ndarray) -> list[dict[str, str]]:
    """Per family the share of tampered frames t flagged, split by whether the car moved between the clean frames
    t-1 and t (a frozen or replayed camera of a standing car shows what it would show anyway); first the benign
    frames (a flag is a false alarm), then the clean frames right after a tampered one."""
    moving = moving_pairs(s)
    before, source = s.combos[:, 1], s.combos[:, 2]

    def row(name: str, m: np.ndarray) -> dict[str, str]:
        share = lambda k: f"{flagged[k].mean():.4f}" if k.any() else "-"  # noqa: E731
        return {"frames": name, "all": share(m), "moving": share(m & moving), "standing": share(m & ~moving)}

    rows = [row("benign", (before == CLEAN) & (source == CLEAN)), row("clean after tampering", (before != CLEAN) & (source == CLEAN))]
    return rows + [row(name, source == k) for k, name in enumerate(FAMILIES)]


def main(argv=None) -> int:
    prog = "python -m detectors.rig_fit"
    p = Parser(prog=prog, description="Fit the rig consistency check on benign training-town pairs and measure it on their validation episodes.")
    p.add_argument("--data", default=DEFAULT_DATA, help="comma-separated training folders (detectors.dataset)")
    p.add_argument("--quantile", type=float, default=QUANTILE, help="the threshold flags a share 1 - QUANTILE of the benign training pairs")
    p.add_argument("--out", default=str(CHECK_FILE), help="where the fitted check goes")
    args = p.parse_args(argv)
    folders = [Path(f) for f in args.data.split(",") if f.strip()]
    try:
        if not 0.5 < args.quantile <= 1.0:
            raise UsageError(f"--quantile must be in (0.5, 1], got {args.quantile}")
        prev, cur, metas, val = read_training_folders(folders)
    except (UsageError, FileNotFoundError, ValueError, KeyError) as e:
        return fail(prog, str(e))
    fit = np.flatnonzero(~val)
    jp, jc = jitter(prev[fit].copy(), cur[fit].copy(), JITTER_SEED)
    benign = np.concatenate([batched_features(prev[fit], cur[fit], "benign pairs"), batched_features(jp, jc, "jittered pairs")])
    card = {
        "command": f"{prog} --data {args.data}" + (f" --quantile {args.quantile}" if args.quantile != QUANTILE else ""),
        "refit": FIT_COMMAND,
        "data": [{"folder": str(f), "pairs": m["pairs"], "seed": m["seed"], "lighting": m.get("lighting", "noon")} for f, m in zip(folders, metas)],
        "jitter_seed": JITTER_SEED,
    }
    check = RigCheck.fit(benign, card, args.quantile)
    s = tamper_samples(prev[val], cur[val], seed=7)
    flagged = check.margin(sample_features(s)) >= 1.0
    rows = validation_rows(s, flagged)
    check = RigCheck(check.offset, check.scale, check.threshold, {**check.card, "validation": {r["frames"]: r["all"] for r in rows}})
    atomic_write_json(Path(args.out), check.to_json())
    print(f"wrote {args.out}: {len(benign)} benign pairs, threshold at their {args.quantile:g} quantile")
    print(f"flagged on {int(val.sum())} validation pairs (each folder's last episode):\n")
    print(markdown_table(rows, list(rows[0])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
