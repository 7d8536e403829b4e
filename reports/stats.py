"""Means over seeds (and routes) with 95 % bootstrap confidence intervals, as the sweep tables print them."""

from __future__ import annotations

import numpy as np
from scipy.stats import bootstrap

CONFIDENCE = 0.95
RESAMPLES = 9999
SEED = 0  # the resampling generator's seed: the same results always print the same interval


def mean_ci(values, confidence: float = CONFIDENCE, seed: int = SEED) -> tuple[float, float, float, int]:
    """(mean, low, high, n): the mean of `values` and its percentile-bootstrap interval (scipy.stats.bootstrap,
    seeded). With one value, or values all equal, the interval is the value itself (nothing to resample)."""
    v = np.asarray(values, float)
    if len(v) == 0:
        raise ValueError("no values to average")
    m = float(v.mean())
    if len(v) == 1 or np.all(v == v[0]):
        return m, m, m, len(v)
    res = bootstrap((v,), np.mean, confidence_level=confidence, n_resamples=RESAMPLES, method="percentile", rng=np.random.default_rng(seed))
    return m, float(res.confidence_interval.low), float(res.confidence_interval.high), len(v)


def format_ci(values, digits: int = 2) -> str:
    """'42.10 [18.00, 66.30] (n=3)'; a single run is just '100.00 (n=1)'."""
    m, lo, hi, n = mean_ci(values)
    if n == 1:
        return f"{m:.{digits}f} (n=1)"
    return f"{m:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}] (n={n})"


def statistic_ci(samples: list, statistic, *, confidence: float = CONFIDENCE, seed: int = SEED) -> tuple[float, float, float]:
    """(value, low, high) of `statistic(*samples)` with a percentile-bootstrap interval that resamples each sample
    on its own (scipy.stats.bootstrap, unpaired, seeded): for differences and ratios of means between groups of runs,
    stratified when each sample is one cell's seeds. A sample of one value is held fixed (nothing to resample);
    where no sample has two distinct values the interval is the value itself. `statistic` reduces each sample's last
    axis (e.g. `x.mean(axis=-1)`): it is called once with every resample stacked on a leading axis."""
    arrays = [np.asarray(s, float) for s in samples]
    if any(len(a) == 0 for a in arrays):
        raise ValueError("every sample needs at least one value")
    value = float(statistic(*arrays))
    free = [i for i, a in enumerate(arrays) if len(a) > 1 and np.any(a != a[0])]
    if not free:
        return value, value, value

    def resampled(*drawn, axis=-1):
        full = list(arrays)
        for i, d in zip(free, drawn):
            full[i] = d
        return statistic(*full)

    res = bootstrap(
        [arrays[i] for i in free],
        resampled,
        confidence_level=confidence,
        n_resamples=RESAMPLES,
        method="percentile",
        vectorized=True,
        rng=np.random.default_rng(seed),
    )
    return value, float(res.confidence_interval.low), float(res.confidence_interval.high)
