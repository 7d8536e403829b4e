import numpy as np

from sim.alarms import alarm_spans, bursts, detection_delays, false_alarms


def flags(n, on):
    a = np.zeros(n, bool)
    a[list(on)] = True
    return a


def test_bursts_are_maximal_runs_of_attacked_frames():
    assert bursts(flags(12, [2, 3, 4, 8, 11])) == [(2, 5), (8, 9), (11, 12)]
    assert bursts(flags(5, [])) == []


def test_delay_per_burst_and_missed_bursts():
    attacked = flags(30, [*range(5, 10), *range(20, 22)])
    alarmed = flags(30, [7, 8, 9, 10])  # the first burst caught 2 frames late, the second missed
    d = detection_delays(attacked, alarmed)
    assert d == {"bursts": 2, "missed": 1, "mean_frames": 2.0, "max_frames": 2}
    assert detection_delays(flags(8, range(0, 8, 4)), flags(8, [0, 5]))["mean_frames"] == 0.5  # d = 4: two bursts, delays 0 and 1


def test_false_alarms_count_onsets_on_clean_frames():
    attacked = flags(20, range(5, 8))
    alarmed = flags(20, [1, 2, 3, 5, 6, 7, 8, 15])  # onsets at 1 (clean), 5 (attacked), 15 (clean); 8 continues 5's alarm
    assert false_alarms(attacked, alarmed) == 2


def test_alarms_compact_to_spans_of_one_label():
    a = [{"frame": f, "label": lab, "score": sc} for f, lab, sc in [(3, "esia", 0.9), (4, "esia", 0.99), (5, "snal", 0.8), (6, "snal", 0.7), (9, "snal", 0.6)]]
    spans = alarm_spans(a)
    assert spans == [
        {"first": 3, "last": 4, "label": "esia", "score": 0.99},  # the span's highest score
        {"first": 5, "last": 6, "label": "snal", "score": 0.8},  # a new label starts a span
        {"first": 9, "last": 9, "label": "snal", "score": 0.6},  # and so does a gap
    ]
    assert alarm_spans(spans) == spans and alarm_spans([]) == []  # spans pass through: an older record compacts the same way
    assert a[1] == {"frame": 4, "label": "esia", "score": 0.99}  # the input is left as it was
