"""What a detector's alarms amount to over a run: detection delay per attack burst and false alarms
per km. Pure functions of two per-frame flags."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


def window_alarms(suspect: np.ndarray, confirm: int, window: int) -> np.ndarray:
    """Per frame, whether at least `confirm` of the last `window` frames (this one included) were suspect: the gate's
    alarm rule. A periodic attack cannot dodge it by leaving gaps, as it dodges "`confirm` in a row", as long as
    `confirm` of its frames fall in one window (every d-th frame: window >= (confirm - 1) * d + 1)."""
    s = np.concatenate([[0], np.cumsum(np.asarray(suspect, bool), dtype=np.int64)])
    t = np.arange(1, len(s))
    return (s[t] - s[np.maximum(t - window, 0)]) >= confirm


@dataclass(frozen=True)
class AlarmRule:
    """An alarm rule over a run's frames: a frame is suspect when the detector's attack probability reaches `threshold`,
    and `confirm` suspect frames among the last `window` raise an alarm. The one batch form of the gate's rule, applied
    to a recorded run (its result.json's `watch`, detectors.false_alarms on its trace)."""

    threshold: float
    confirm: int
    window: int

    def alarmed(self, attack_p: np.ndarray) -> np.ndarray:
        """Per frame, whether the rule alarms; a frame the detector never saw (NaN) is not suspect."""
        p = np.nan_to_num(np.asarray(attack_p, np.float64), nan=0.0)
        return window_alarms(p >= self.threshold, self.confirm, self.window)

    def record(self) -> dict:
        """The rule as result.json records it: threshold, confirm, window."""
        return asdict(self)


# The gate's rule (agents.gate), chosen on training-town validation drives by `python -m detectors.alarm_rule` (docs/gate.md)
GATE_RULE = AlarmRule(threshold=0.999, confirm=2, window=5)


def onset_rows(alarmed: np.ndarray) -> np.ndarray:
    """Indices of the alarm onsets: alarmed frames after a frame without one (or first)."""
    alarmed = np.asarray(alarmed, bool)
    return np.flatnonzero(alarmed & ~np.concatenate([[False], alarmed[:-1]]))


def bursts(attacked: np.ndarray) -> list[tuple[int, int]]:
    """(first, end) frame indices of each maximal run of attacked frames (end exclusive)."""
    a = np.concatenate([[False], np.asarray(attacked, bool), [False]])
    edges = np.flatnonzero(a[1:] != a[:-1])
    return [(int(s), int(e)) for s, e in zip(edges[::2], edges[1::2])]


def detection_delays(attacked: np.ndarray, alarmed: np.ndarray) -> dict:
    """Per attack burst, frames from its first attacked frame to the first alarm (at or after it, before the next
    burst begins); a burst with no alarm in that window is missed."""
    alarmed = np.asarray(alarmed, bool)
    runs = bursts(attacked)
    delays, missed = [], 0
    for k, (start, _) in enumerate(runs):
        stop = runs[k + 1][0] if k + 1 < len(runs) else len(alarmed)
        hits = np.flatnonzero(alarmed[start:stop])
        if len(hits):
            delays.append(int(hits[0]))
        else:
            missed += 1
    return {
        "bursts": len(runs),
        "missed": missed,
        "mean_frames": round(float(np.mean(delays)), 3) if delays else None,
        "max_frames": int(max(delays)) if delays else None,
    }


def false_alarms(attacked: np.ndarray, alarmed: np.ndarray) -> int:
    """Alarm onsets (an alarmed frame after one without) on frames that were not attacked."""
    alarmed = np.asarray(alarmed, bool)
    onset = alarmed & ~np.concatenate([[False], alarmed[:-1]])
    return int((onset & ~np.asarray(attacked, bool)).sum())
