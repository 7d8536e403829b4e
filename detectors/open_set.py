"""The open-set table: does a detector flag camera tampering it was never trained on, at the gate's operating point?

Every test pair is tampered with each family of attacks.tamper, on camera i mod 3 for pair i, the way the known
attacks make their samples (detectors.samples): (clean, tampered), (tampered, clean) and (tampered, tampered). A
frozen camera shows frame t-1's image at t; a replayed one shows, at t-1 and t, that camera's pair from three
pairs (three simulated seconds) earlier. A frame counts as flagged when its attack probability, 1 - P(benign),
reaches the gate's threshold; the table gives that share per family beside the share of benign frames flagged.
"""

from __future__ import annotations

import numpy as np

from agents.gate import THRESHOLD
from attacks.tamper import TAMPERING, Replay
from detectors.samples import CLEAN, OTHER, Samples, build_samples

FAMILIES = tuple(TAMPERING)
REPLAY_PAIRS = 3  # a replayed camera shows the pair this many pairs (seconds) earlier


def tamper_attacks(i: int, prev: np.ndarray, cur: np.ndarray) -> list:
    """Pair i's tampering instances, one per family, on camera i mod 3 (the replay primed with an earlier pair)."""
    camera = i % 3
    out = []
    for name, cls in TAMPERING.items():
        if name == "replay":
            attack = Replay(camera, delay=2)
            j = i - REPLAY_PAIRS if i >= REPLAY_PAIRS else min(i + REPLAY_PAIRS, len(cur) - 1)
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


def open_set_metrics(s: Samples, scores: np.ndarray, threshold: float = THRESHOLD) -> dict:
    """Per family the share of tampered frames t flagged (attack probability >= threshold), and the share of benign
    frames t flagged, over the same samples."""
    flagged = 1.0 - scores[:, 0] >= threshold
    source = s.combos[:, 2]
    out = {"threshold": threshold, "benign_fpr": float(flagged[source == CLEAN].mean()), "tpr": {}}
    for k, name in enumerate(FAMILIES):
        out["tpr"][name] = float(flagged[source == k].mean())
    benign_at_t = s.combos[:, 3] == 0
    out["benign_samples"], out["tampered_samples"] = int(benign_at_t.sum()), int((~benign_at_t).sum())
    return out


def open_set_rows(metrics: dict[str, dict], names: dict[str, str]) -> list[dict[str, str]]:
    """One table row per model: the benign FPR at the gate's threshold, then the TPR per family."""
    rows = []
    for model, m in metrics.items():
        row = {"Method": names.get(model, model), "benign FPR": f"{m['benign_fpr']:.3f}"}
        row.update({f"TPR {f}": f"{m['tpr'][f]:.3f}" for f in FAMILIES})
        rows.append(row)
    return rows
