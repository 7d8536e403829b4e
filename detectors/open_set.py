"""The open-set table: does a detector flag camera tampering it was never trained on, at the gate's operating point?

Every test pair is tampered with each family of attacks.tamper but the delayed feeds, on camera i mod 3 for pair i, the way the known
attacks make their samples (detectors.samples): (clean, tampered), (tampered, clean) and (tampered, tampered). A
frozen camera shows frame t-1's image at t; a replayed one shows, at t-1 and t, that camera's pair from three
pairs (three simulated seconds) earlier (or later, for the first three; at an episode's start, the end of the one
before: then another route's images). A frame counts as flagged when its attack probability, 1 - P(benign),
reaches the gate's threshold; the table gives that share per family (also over the pairs where the car moved)
beside the share of benign frames, clean at t-1 and t, flagged.
"""

from __future__ import annotations

import numpy as np

from attacks.tamper import TAMPERING, Delay, Replay
from detectors.samples import CLEAN, OTHER, Samples, build_samples
from gate.rule import THRESHOLD

# The delayed feeds are left out: a pair of delayed frames is a pair of earlier clean frames, which only the car's
# own motion at the time (not in these samples) can set apart.
FAMILIES = tuple(name for name, cls in TAMPERING.items() if not issubclass(cls, Delay))
REPLAY_PAIRS = 3  # a replayed camera shows the pair this many pairs (seconds) earlier


def tamper_attacks(i: int, prev: np.ndarray, cur: np.ndarray) -> list:
    """Pair i's tampering instances, one per family, on camera i mod 3 (the replay primed with an earlier pair)."""
    camera = i % 3
    out = []
    for name in FAMILIES:
        cls = TAMPERING[name]
        if name == "replay":
            attack = Replay(camera, delay=2)
            j = i - REPLAY_PAIRS if i >= REPLAY_PAIRS else min(i + REPLAY_PAIRS, len(cur) - 1)
            if j == i:  # too few pairs for three seconds: the nearest other one
                j = (i + 1) % len(cur)
            rng = np.random.default_rng(0)
            attack(prev[j], rng)
            attack(cur[j], rng)
        else:
            attack = cls(camera)
        out.append(attack)
    return out


def tamper_samples(prev: np.ndarray, cur: np.ndarray, seed: int, progress: bool = True) -> Samples:
    """The test pairs with every tampering family; every tampered frame t is labelled OTHER."""
    return build_samples(prev, cur, seed, attack_fn=lambda i: tamper_attacks(i, prev, cur), labels=tuple(OTHER for _ in FAMILIES), progress=progress)


MOVED = 0.05  # the car moved between t-1 and t where every camera changed in at least this share of its pixels


def moving_pairs(s: Samples) -> np.ndarray:
    """Per sample, whether the car moved between its clean frames t-1 and t (every camera changed in a share MOVED
    of its pixels; a car or a walker passing a standing car changes a few): a frozen or replayed camera of a
    standing car shows what the live one would."""
    changed = np.array([min((s.cur[i, k] != s.prev[i, k]).any(-1).mean() for k in range(3)) for i in range(len(s.cur))])
    return (changed >= MOVED)[s.combos[:, 0]]


def open_set_metrics(s: Samples, scores: np.ndarray, threshold: float = THRESHOLD) -> dict:
    """Per family the share of tampered frames t flagged (attack probability >= threshold), over all pairs and over
    those where the car moved; the share of benign frames flagged (clean t-1 and t: a false alarm); and of clean
    frames t right after a tampered t-1 (the frame is clean, the change from t-1 is not)."""
    flagged = 1.0 - scores[:, 0] >= threshold
    before, source = s.combos[:, 1], s.combos[:, 2]
    moving = moving_pairs(s)
    benign = (before == CLEAN) & (source == CLEAN)
    out = {"threshold": threshold, "benign_fpr": float(flagged[benign].mean()), "after_tampering": float(flagged[(before != CLEAN) & (source == CLEAN)].mean())}
    out["tpr"] = {name: float(flagged[source == k].mean()) for k, name in enumerate(FAMILIES)}
    out["tpr_moving"] = {name: float(flagged[(source == k) & moving].mean()) for k, name in enumerate(FAMILIES)}
    out["benign_samples"], out["tampered_samples"] = int(benign.sum()), int((source != CLEAN).sum())
    out["moving_pairs"] = float(moving[benign].mean())
    return out


class Mahalanobis:
    """How far a frame's pooled AD² features lie from the benign ones: the squared Mahalanobis distance to a
    Gaussian fitted on benign training frames (shared covariance, shrunk towards its diagonal to stay invertible)."""

    def __init__(self, benign: np.ndarray, shrink: float = 0.05) -> None:
        self.mean = benign.mean(0)
        cov = np.cov(benign - self.mean, rowvar=False)
        cov = (1 - shrink) * cov + shrink * np.diag(np.diag(cov))
        self.precision = np.linalg.inv(cov)

    def __call__(self, feats: np.ndarray) -> np.ndarray:
        d = feats - self.mean
        return np.einsum("ij,jk,ik->i", d, self.precision, d)


def tpr_at_fpr(benign: np.ndarray, positive: np.ndarray, fpr: float) -> float:
    """Share of `positive` scores above the threshold that flags a share `fpr` of the `benign` scores."""
    return float((positive > np.quantile(benign, 1.0 - fpr)).mean())


def compare(scorers: dict[str, np.ndarray], s: Samples, fpr: float) -> list[dict[str, str]]:
    """One row per scorer (higher = more suspect, one score per sample of `s`): per family, the TPR at the benign
    FPR `fpr` and the AUROC of benign frames t against that family's."""
    from sklearn.metrics import roc_auc_score

    source = s.combos[:, 2]
    rows = []
    for name, score in scorers.items():
        benign = score[source == CLEAN]
        row = {"score": name}
        for k, family in enumerate(FAMILIES):
            pos = score[source == k]
            auc = roc_auc_score(np.r_[np.zeros(len(benign)), np.ones(len(pos))], np.r_[benign, pos])
            row[family] = f"{tpr_at_fpr(benign, pos, fpr):.3f} ({auc:.3f})"
        rows.append(row)
    return rows


def main(argv=None) -> int:
    from pathlib import Path

    from core.cli import Parser, UsageError, fail, writable_dir
    from core.io import atomic_write_text
    from detectors.ad2 import AD2
    from detectors.train import read_training_folders
    from reports.tables import markdown_table

    prog = "python -m detectors.open_set"
    p = Parser(prog=prog, description="Choose an open-set score on training-town data: each candidate's TPR per tampering family at a fixed benign FPR.")
    p.add_argument("--data", default="data/detect_train", help="training folder(s): Mahalanobis fits on all but each folder's last episode, which is scored")
    p.add_argument("--weights", default="detectors/ad2.safetensors", help="comma-separated AD² weights to compare")
    p.add_argument("--fpr", type=float, default=0.01, help="benign false-positive rate at which TPRs are read")
    p.add_argument("--fit-pairs", type=int, default=1000, help="benign training pairs the Mahalanobis Gaussian is fitted on")
    p.add_argument("--out", default="runs/open_set")
    args = p.parse_args(argv)
    try:
        if not 0 < args.fpr < 1 or args.fit_pairs < 10:
            raise UsageError("--fpr must be in (0, 1) and --fit-pairs >= 10")
        prev, cur, _, val = read_training_folders([Path(f) for f in args.data.split(",") if f.strip()])
        detectors = {Path(w).stem: AD2(w) for w in args.weights.split(",") if w.strip()}
        out = writable_dir(Path(args.out))
    except (UsageError, FileNotFoundError, ValueError, KeyError) as e:
        return fail(prog, str(e))
    fit = np.flatnonzero(~val)
    fit = fit[np.linspace(0, len(fit) - 1, min(args.fit_pairs, len(fit))).round().astype(int)]
    s = tamper_samples(prev[val], cur[val], seed=7)
    scorers = {}
    for name, det in detectors.items():
        batches = [s.frames(np.arange(i, min(i + 64, len(s)))) for i in range(0, len(s), 64)]
        probs = np.concatenate([det.predict(a, b)[1] for a, b in batches])
        scorers[f"{name}: 1 - P(benign)"] = -np.log(np.maximum(probs[:, 0].astype(np.float64), 1e-300))  # its order, without 1 - p's rounding
        maha = Mahalanobis(det.features(prev[fit], cur[fit]))
        scorers[f"{name}: Mahalanobis"] = np.concatenate([maha(det.features(a, b)) for a, b in batches])
    rows = compare(scorers, s, args.fpr)
    text = f"TPR at benign FPR {args.fpr:g} (AUROC), {int(val.sum())} validation pairs of {args.data}\n\n" + markdown_table(rows, list(rows[0])) + "\n"
    atomic_write_text(out / "choice.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
