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


def test_the_fit_flags_with_the_fewest_wedges_a_sure_call_allows_for_the_benign_rate_asked():
    from detectors.lidar_check_fit import MAX_CONFIDENCE, choose

    rng = np.random.default_rng(0)
    p = rng.uniform(0.0, 0.5, (1000, 3, len(REACH_M), WEDGES))  # unsure calls everywhere ...
    ranges = np.full((1000, 3, WEDGES), np.inf, np.float32)  # ... of a rig the lidar shows empty
    p[:50, 1, 1, 4] = 0.999  # one wedge sure of something near on 5 % of the frames: too often for a single wedge
    confidence, wedges = choose(p, ranges, benign_rate=0.01)
    assert wedges == 2 and 0.5 <= confidence <= MAX_CONFIDENCE
    assert (flagged_wedges(p, ranges, confidence) >= wedges).mean() <= 0.01
    confidence, wedges = choose(p, ranges, benign_rate=0.1)  # a tenth of the frames may flag: one wedge will do
    assert wedges == 1


def test_the_fit_tampers_each_episode_afresh_with_lags_in_its_own_frames():
    from detectors.lidar_check_fit import tampered

    views = np.arange(8, dtype=np.uint8)[:, None, None, None, None] * np.ones((8, 3, 2, 2, 3), np.uint8)
    episode = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    out = tampered(views, episode, "delay500ms", None, seed=0)  # 10 frames at 20 Hz: 5 of these 10-Hz frames
    assert out[:, 0, 0, 0, 0].tolist() == [0, 0, 0, 0, 4, 4, 4, 4]  # each episode shows its own first frame
    frozen = tampered(views, episode, "freeze", 2, seed=0)
    assert frozen[:, 2, 0, 0, 0].tolist() == [0, 0, 0, 0, 4, 4, 4, 4] and (frozen[:, :2] == views[:, :2]).all()


def test_the_shipped_check_loads_with_its_flagging_point_and_a_missing_file_names_the_fit(tmp_path):
    from core.plugins import PluginLoadError
    from detectors.lidar_check import FIT_COMMAND, WEIGHTS, LidarCheck

    check = LidarCheck()
    card = __import__("json").loads(WEIGHTS.with_suffix(".json").read_text())
    assert (check.confidence, check.wedges) == (card["confidence"], card["wedges"]) and 0.5 <= check.confidence < 1 and check.wedges >= 1
    assert list(check.learned_files) == [str(WEIGHTS)]
    margin = check.margin(np.full((3, 96, 160, 3), 128, np.uint8), np.zeros((0, 3), np.float32))
    assert margin == 0.0  # nothing to contradict: the lidar sees nothing, a grey camera is sure of nothing near
    with pytest.raises(PluginLoadError, match=FIT_COMMAND):
        LidarCheck(tmp_path / "none.safetensors")
