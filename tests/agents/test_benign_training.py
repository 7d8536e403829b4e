"""Demonstrations and training across benign variation: each episode's light and camera are a pure function of its
seed, dusk never enters a training set, and the augmentation spans camera change without leaving the input range."""

import numpy as np
import pytest
import torch

from agents.collect import Benign, main, parse_lightings, parse_range
from agents.training import augment
from core.cli import UsageError
from worlds.lighting import HELD_OUT


def test_the_default_benign_draw_records_noon_with_a_perfect_camera():
    assert all(Benign().draw(seed) == ("noon", 1.0, 0.0) for seed in range(20))


def test_each_episode_draws_its_light_and_camera_from_its_seed_alone():
    b = Benign(("noon", "morning", "overcast"), (0.8, 1.2), (0.0, 3.0))
    draws = [b.draw(seed) for seed in range(60)]
    assert draws == [b.draw(seed) for seed in range(60)]
    assert {d[0] for d in draws} == {"noon", "morning", "overcast"}
    assert all(0.8 <= d[1] <= 1.2 and 0.0 <= d[2] <= 3.0 for d in draws)


def test_the_held_out_light_is_refused_for_demonstrations(capsys):
    with pytest.raises(UsageError, match="held out"):
        parse_lightings(f"noon,{HELD_OUT}")
    assert main(["--lightings", HELD_OUT, "--out", "/nonexistent/never"]) == 2
    assert "held out" in capsys.readouterr().err


@pytest.mark.parametrize("text", ["2", "1.2,0.8", "a,b", "0.1,1"])
def test_a_bad_range_is_one_usage_error(text):
    with pytest.raises(UsageError):
        parse_range("--exposure", text, 0.2, 3.0)


def test_augmentation_darkens_and_tints_within_the_input_range():
    cams = torch.zeros(256, 3, 3, 8, 10)  # mid-grey, normalised
    out = augment(cams, np.random.default_rng(0))
    assert out.min() >= -0.5 and out.max() <= 0.5
    means = out.mean(dim=(1, 3, 4))  # per sample and colour channel
    assert means.min() < -0.15 and means.max() > 0.05  # exposures from about half to 1.3 times
    tint = means.max(dim=1).values - means.min(dim=1).values
    assert tint.max() > 0.05  # the channels move apart: colour balance
    assert torch.equal(out, augment(cams, np.random.default_rng(0)))  # the same generator, the same batch
