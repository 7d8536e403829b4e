"""The camera-against-lidar check: its wedge geometry, its numpy inference, and what counts as a contradiction."""

import numpy as np
import pytest
import torch

from agents.inputs import lidar_bev
from detectors.lidar_check import (
    CLOSE_M,
    REACH_M,
    WEDGES,
    LidarCheckNet,
    NumpyLidarCheckNet,
    contradictions,
    flagged_wedges,
    wedge_ranges,
)


def ranges_of(*points):
    return wedge_ranges(lidar_bev(np.array(points, np.float32))[None])[0]


def test_a_return_lands_in_the_wedge_of_the_camera_that_sees_it():
    ahead = ranges_of((9.3, 0.0, 1.0))  # 8 m straight ahead of the cameras (1.3 m ahead of the car's centre)
    assert np.isinf(ahead[[0, 2]]).all()  # the side cameras look 10-110 degrees off the axis
    hit = np.flatnonzero(np.isfinite(ahead[1]))
    assert set(hit) <= {4, 5} and len(hit) and abs(ahead[1, hit].min() - 8.0) < 0.5
    left = ranges_of((1.3, 5.0, 1.0))  # 5 m to the left: 30 degrees left of the left camera's axis
    assert np.flatnonzero(np.isfinite(left[0])).tolist() == [2] and np.isinf(left[1:]).all()
    assert np.isinf(ranges_of((9.3, 0.0, 0.1))).all()  # the road itself (under 0.2 m) is no return


def test_the_numpy_copy_computes_what_the_network_does():
    torch.manual_seed(0)
    net = LidarCheckNet()
    with torch.no_grad():  # BatchNorm statistics other than the identity, so the fold is tested
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 2.0)
    net.eval()
    views = np.random.default_rng(1).integers(0, 256, (4, 48, 80, 3)).astype(np.uint8)
    with torch.no_grad():
        want = torch.sigmoid(net(torch.from_numpy(views).permute(0, 3, 1, 2).float() / 255 - 0.5)).numpy()
    got = NumpyLidarCheckNet(net)(views)
    assert got.shape == (4, len(REACH_M), WEDGES) and np.abs(got - want).max() < 1e-5


def test_a_sure_call_the_lidar_contradicts_counts_and_one_it_bears_out_does_not():
    p = np.full((1, 3, len(REACH_M), WEDGES), 0.5)
    ranges = np.full((1, 3, WEDGES), np.inf, np.float32)
    p[0, 1, :, 4] = (0.0, 0.99, 0.99)  # the centre camera sure of something 6-10 m away in wedge 4 ...
    assert contradictions(p, ranges)[0, 1, 4] == pytest.approx(0.99)  # ... where the lidar has nothing: a phantom
    ranges[0, 1, 4] = 8.0
    assert contradictions(p, ranges)[0, 1, 4] == 0.0  # the lidar has it at 8 m
    ranges[0, 1, 4] = 12.0
    assert contradictions(p, ranges)[0, 1, 4] == 0.0  # 12 m: inside the margin past 10 m, no contradiction either
    p[0, 2, :, 7] = 0.01  # the right camera sure of nothing within 15 m ...
    ranges[0, 2, 7] = CLOSE_M - 1  # ... where the lidar has a return 5 m away: a stale view
    assert contradictions(p, ranges)[0, 2, 7] == pytest.approx(0.99)
    assert flagged_wedges(p, ranges, 0.98).tolist() == [1] and flagged_wedges(p, ranges, 0.995).tolist() == [0]


def test_the_check_is_the_gates_and_refused_without_a_fallback():
    from core.cli import UsageError
    from testbed.runspec import RunSpec

    with pytest.raises(UsageError, match="--lidar-check is the gate's"):
        RunSpec(agent="expert", detector="ad2", lidar_check=True).check()
