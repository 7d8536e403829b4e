import numpy as np

from sim.alarms import bursts, detection_delays, false_alarms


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
