"""The alarm rule, written once: the gate's frame-by-frame window alarms on exactly the frames the batch rule finds."""

import numpy as np
import pytest

from gate.rule import GATE_RULE, AlarmRule


@pytest.mark.parametrize("rule", [GATE_RULE, AlarmRule(0.5, 1, 1), AlarmRule(0.9, 2, 2), AlarmRule(0.99, 3, 9)])
def test_the_streaming_rule_alarms_on_the_frames_the_batch_rule_finds(rule):
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = np.where(rng.random(200) < 0.3, 1.0 - rng.random(200) * 1e-3, rng.random(200))  # bursts of near-certain attacks
        stream = rule.stream()
        pushed = [stream.push(float(x)) for x in p]
        assert [a for _, a in pushed] == rule.alarmed(p).tolist()
        assert [s for s, _ in pushed] == (p >= rule.threshold).tolist()


def test_a_rule_that_can_never_alarm_or_always_would_is_refused():
    for threshold, confirm, window in ((0.0, 2, 5), (1.5, 2, 5), (0.999, 0, 5), (0.999, 3, 2)):
        with pytest.raises(ValueError, match="alarm rule"):
            AlarmRule(threshold, confirm, window)
