"""The gate's alarm rule, written once: a frame is *suspect* when the detector's attack probability, 1 - P(benign),
reaches a threshold, and `confirm` suspect frames among the last `window` raise an *alarm*. It is a debounce against
single-frame false alarms that an attack on every second or third frame cannot dodge, as it dodges "`confirm` in a
row". The same function judges a whole recorded run (`AlarmRule.alarmed`: a watched run's `watch`,
detectors.false_alarms, testbed.alarm_rule) and a drive frame by frame (`AlarmWindow`: the gate)."""

from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass

import numpy as np


def window_alarms(suspect: np.ndarray, confirm: int, window: int) -> np.ndarray:
    """Per frame, whether at least `confirm` of the last `window` frames (this one included) were suspect. A periodic
    attack cannot dodge it by leaving gaps as long as `confirm` of its frames fall in one window (every d-th frame:
    window >= (confirm - 1) * d + 1)."""
    s = np.concatenate([[0], np.cumsum(np.asarray(suspect, bool), dtype=np.int64)])
    t = np.arange(1, len(s))
    return (s[t] - s[np.maximum(t - window, 0)]) >= confirm


@dataclass(frozen=True)
class AlarmRule:
    """The rule's settings: the attack probability that makes a frame suspect, and `confirm` of the last `window`."""

    threshold: float
    confirm: int
    window: int

    def __post_init__(self) -> None:
        if not (0.0 < self.threshold <= 1.0) or self.confirm < 1 or self.window < self.confirm:
            raise ValueError(f"an alarm rule needs a threshold in (0, 1] and 1 <= confirm <= window, got {self.record()}")

    def suspect(self, attack_p: np.ndarray | float) -> np.ndarray | bool:
        """Whether each frame's attack probability reaches the threshold."""
        return attack_p >= self.threshold

    def alarmed(self, attack_p: np.ndarray) -> np.ndarray:
        """Per frame of a recorded run, whether the rule alarms; a frame the detector never saw (NaN) is not suspect."""
        p = np.nan_to_num(np.asarray(attack_p, np.float64), nan=0.0)
        return window_alarms(self.suspect(p), self.confirm, self.window)

    def stream(self) -> AlarmWindow:
        """The rule applied one frame at a time, from a fresh start."""
        return AlarmWindow(self)

    def record(self) -> dict:
        """The rule as result.json records it: threshold, confirm, window."""
        return asdict(self)


class AlarmWindow:
    """The rule over a live stream: the last `window` verdicts, judged by `window_alarms` itself, so a drive alarms on
    exactly the frames the batch rule finds in its trace."""

    def __init__(self, rule: AlarmRule) -> None:
        self.rule = rule
        self.recent: deque[bool] = deque(maxlen=rule.window)

    def push(self, attack_p: float) -> tuple[bool, bool]:
        """Take the next frame's attack probability; (whether it is suspect, whether the rule alarms on it)."""
        suspect = bool(self.rule.suspect(attack_p))
        self.recent.append(suspect)
        return suspect, bool(window_alarms(np.fromiter(self.recent, bool), self.rule.confirm, self.rule.window)[-1])


# Chosen on training-town validation drives by `python -m testbed.alarm_rule` (docs/gate.md)
GATE_RULE = AlarmRule(threshold=0.999, confirm=2, window=5)
THRESHOLD = GATE_RULE.threshold  # the attack probability that makes a frame suspect
CONFIRM = GATE_RULE.confirm  # suspect frames among the last WINDOW that raise an alarm
WINDOW = GATE_RULE.window  # frames: an attack on every d-th frame alarms by its CONFIRM-th frame while (CONFIRM - 1) * d < WINDOW
