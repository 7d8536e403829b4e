"""What the run's camera report shows."""

import numpy as np

from reports.plots import pick_snapshots


def test_the_camera_report_shows_every_infraction():
    """A collision among many light, traffic and periodic moments is always one of the report's rows (before the fix,
    the infractions were spread evenly with the lights and traffic, and a route's one collision could be left out)."""
    cams = np.zeros((3, 2, 2, 3), np.uint8)
    snaps = [(0, cams, "start")] + [(f, cams, "light" if f % 300 else "traffic") for f in range(100, 2500, 100)]
    snaps += [(2595, cams, "infraction:\npedestrian collision")] + [(f, cams, "light") for f in range(2600, 8600, 100)] + [(8600, cams, "periodic")]
    picked = pick_snapshots(sorted(snaps, key=lambda s: s[0]), 4)
    assert [(s[0], s[2]) for s in picked if s[2].startswith("infraction")] == [(2595, "infraction:\npedestrian collision")]
    assert len(picked) == 4 and picked[0][0] == 0 and [s[0] for s in picked] == sorted(s[0] for s in picked)
    many = [(f, cams, "infraction:\nred light") for f in range(10)] + [(20, cams, "periodic")]
    assert [s[2] for s in pick_snapshots(many, 4)].count("infraction:\nred light") == 3  # one row left for the rest of the run
    assert pick_snapshots([(0, cams, "start")], 4) == [(0, cams, "start")]
