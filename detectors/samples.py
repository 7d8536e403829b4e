"""The detection samples built from clean (t-1, t) camera pairs, deterministically from a seed.

Each clean pair gives the paper's 10 samples: (clean, clean), and for each attack (clean, attack),
(attack, clean), (attack, attack); the label is the class at t, so the split is 4 benign : 2 per attack.
SNAL alternates ε 4 / 8 over the pairs and ESIA cycles low / med / high. Only the clean pairs are stored:
the attacked frames are made again from the seed whenever the samples are loaded, bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from attacks.esia import ESIA, SEVERITY
from attacks.poltergeist import Poltergeist
from attacks.snal import EPSILONS, SNAL
from sim.contracts import DETECTOR_LABELS

ATTACKS = DETECTOR_LABELS[1:]  # poltergeist, snal, esia: label k + 1 is attack k
SNAL_EPSILONS = EPSILONS
ESIA_SEVERITIES = tuple(SEVERITY)
CLEAN = -1  # source code of a clean frame in `combos`; attack k's frame is k
SAMPLES_PER_PAIR = 1 + 3 * len(ATTACKS)
OTHER = len(DETECTOR_LABELS)  # the label of a frame that is not benign and none of the known attacks (outlier exposure)
KNOWN_LABELS = tuple(range(1, OTHER))  # labels of the three known attacks, in attack order


def combos(n_pairs: int, labels: tuple[int, ...] = KNOWN_LABELS) -> np.ndarray:
    """(n_pairs * (1 + 3 * len(labels)), 4) int: pair index, source of frame t-1, source of frame t, label (index into
    DETECTOR_LABELS, or OTHER); attack k's frames carry `labels[k]` at t, and a clean frame t is benign."""
    rows = []
    for i in range(n_pairs):
        rows.append((i, CLEAN, CLEAN, 0))
        for k, label in enumerate(labels):
            rows += [(i, CLEAN, k, label), (i, k, CLEAN, 0), (i, k, k, label)]
    return np.array(rows, np.int64).reshape(-1, 4)


def attacks_for_pair(i: int, snal_bank=None) -> list:
    """The three attack instances used on pair `i` (SNAL's ε and ESIA's severity rotate over the pairs)."""
    return [Poltergeist(), SNAL(SNAL_EPSILONS[i % len(SNAL_EPSILONS)], bank=snal_bank), ESIA(ESIA_SEVERITIES[i % len(ESIA_SEVERITIES)])]


@dataclass
class Samples:
    """Clean pairs plus their attacked frames, and the 10 sample combinations per pair."""

    prev: np.ndarray  # (P, 3, H, W, 3) uint8, clean frame t-1
    cur: np.ndarray  # (P, 3, H, W, 3) uint8, clean frame t
    attacked_prev: np.ndarray  # (P, A attacks, 3, H, W, 3) uint8
    attacked_cur: np.ndarray  # (P, A attacks, 3, H, W, 3) uint8
    combos: np.ndarray  # (N, 4): pair, prev source, cur source, label

    def __len__(self) -> int:
        return len(self.combos)

    @property
    def labels(self) -> np.ndarray:
        return self.combos[:, 3]

    def frames(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """uint8 (len(idx), 3, H, W, 3) frames t-1 and t of the samples `idx`."""
        c = self.combos[idx]
        prev = np.where((c[:, 1] == CLEAN)[:, None, None, None, None], self.prev[c[:, 0]], self.attacked_prev[c[:, 0], np.maximum(c[:, 1], 0)])
        cur = np.where((c[:, 2] == CLEAN)[:, None, None, None, None], self.cur[c[:, 0]], self.attacked_cur[c[:, 0], np.maximum(c[:, 2], 0)])
        return prev, cur


def build_samples(prev: np.ndarray, cur: np.ndarray, seed: int, *, attack_fn=None, labels: tuple[int, ...] = KNOWN_LABELS, progress: bool = True) -> Samples:
    """Attack every clean pair with each attack (t-1 and t, in that order, by the same instance), from `seed`; returns
    all samples.

    `attack_fn(i)` gives pair i's attacks, one per entry of `labels` (default: attacks_for_pair, the three known ones)."""
    if attack_fn is None:
        bank = SNAL().bank  # load the ghost bank once
        attack_fn = lambda i: attacks_for_pair(i, bank)  # noqa: E731
    n = len(prev)
    att_prev = np.empty((n, len(labels), *prev.shape[1:]), np.uint8)
    att_cur = np.empty_like(att_prev)
    for i in tqdm(range(n), desc="attacking pairs", unit="pair", disable=not progress, leave=False):
        for k, attack in enumerate(attack_fn(i)):
            att_prev[i, k] = attack(prev[i], np.random.default_rng([seed, i, k, 0]))
            att_cur[i, k] = attack(cur[i], np.random.default_rng([seed, i, k, 1]))
    return Samples(prev, cur, att_prev, att_cur, combos(n, labels))
