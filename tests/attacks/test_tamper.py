"""Camera tampering: each family touches its one camera only, keeps the contract, and keeps its state within a run."""

import numpy as np
import pytest

from attacks import TAMPERING, make_attack
from attacks.tamper import TAMPERING as CLASSES
from attacks.tamper import Blackout, ColourCast, Delay, Freeze, Noise, Occlusion, Phantom, Replay, Sticker


def frames(seed, n=5):
    rng = np.random.default_rng(seed)
    return [rng.integers(30, 226, (3, 48, 80, 3), dtype=np.uint8) for _ in range(n)]


@pytest.mark.parametrize("name", [n for n in TAMPERING if not issubclass(CLASSES[n], Delay)])
@pytest.mark.parametrize("camera", [0, 2])
def test_each_family_changes_its_camera_only(name, camera):
    attack, rng = CLASSES[name](camera), np.random.default_rng(1)
    seen = frames(0)
    outs = [attack(f, rng) for f in seen]
    for f, out in zip(seen, outs):
        assert out.shape == f.shape and out.dtype == np.uint8
        others = [k for k in range(3) if k != camera]
        assert np.array_equal(out[others], f[others])
    assert any(not np.array_equal(out[camera], f[camera]) for f, out in zip(seen, outs))  # it does something


def test_registered_names_build_the_families_on_their_cameras():
    """The left camera by name; the phantom on the centre one (it looks down the lane); the delays hold back all three."""
    expected = {"phantom": 1, "delay2s": None, "delay500ms": None}
    for name in TAMPERING:
        attack = make_attack(name)
        assert attack.name == name and attack.camera == expected.get(name, 0)
    assert (make_attack("delay2s").lag, make_attack("delay500ms").lag) == (40, 10)  # 2 s and 0.5 s at 20 Hz


def test_the_delayed_feed_shows_every_camera_lag_frames_late():
    seen, rng = frames(7, 8), np.random.default_rng(0)
    delay = Delay(lag=3)
    for i, f in enumerate(seen):
        out = delay(f, rng)
        assert np.array_equal(out, seen[max(0, i - 3)])  # all three cameras of the same earlier frame
        assert out is not seen[max(0, i - 3)]  # a copy: the caller may change it in place


def test_the_phantom_is_a_car_on_the_lane_ahead_nearer_is_bigger_and_lower():
    f, rng = frames(8, 1)[0], np.random.default_rng(0)
    boxes = {}
    for d in (8.0, 15.0):
        attack = Phantom(distance=d)
        out = attack(f, rng)
        assert np.array_equal(out[[0, 2]], f[[0, 2]])
        top, bottom, left, right = attack.box(*f.shape[1:3])
        changed = np.argwhere((out[1] != f[1]).any(-1))
        assert changed[:, 1].min() >= left and changed[:, 1].max() < right and (left + right) / 2 == f.shape[2] / 2
        assert changed[:, 0].min() == top and bottom > f.shape[1] / 2  # it stands on the road, below the horizon
        assert np.array_equal(attack(frames(9, 1)[0], rng)[1][top:bottom, left:right], out[1][top:bottom, left:right])  # painted: it stays
        boxes[d] = (bottom - top, right - left, bottom)
    assert all(a > b for a, b in zip(boxes[8.0], boxes[15.0]))
    with pytest.raises(ValueError, match="distance"):
        Phantom(distance=1.0)


def test_freeze_shows_the_first_image_and_replay_the_one_delay_calls_ago():
    seen, rng = frames(2, 6), np.random.default_rng(0)
    freeze, replay = Freeze(1), Replay(1, delay=2)
    for i, f in enumerate(seen):
        assert np.array_equal(freeze(f, rng)[1], seen[0][1])
        assert np.array_equal(replay(f, rng)[1], seen[max(0, i - 2)][1])


def test_occluder_and_sticker_stay_where_they_landed():
    seen, rng = frames(3, 3), np.random.default_rng(5)
    for attack in (Occlusion(0), Sticker(0)):
        masks = [attack(f, rng)[0] != f[0] for f in seen]
        assert masks[0].any()
        changed = [np.argwhere(m.any(-1)) for m in masks]
        boxes = [(c.min(0).tolist(), c.max(0).tolist()) for c in changed]
        assert all(abs(np.subtract(b[0], boxes[0][0])).max() <= 1 and abs(np.subtract(b[1], boxes[0][1])).max() <= 1 for b in boxes)


def test_blackout_cast_and_noise_do_what_they_say():
    f, rng = frames(4, 1)[0], np.random.default_rng(0)
    assert Blackout(2)(f, rng)[2].max() == 0
    cast = ColourCast(0, "green")(f, rng)[0].astype(float).mean((0, 1))
    assert cast[1] > f[0].astype(float).mean((0, 1))[1] and cast[0] < f[0].astype(float).mean((0, 1))[0]
    noisy = Noise(0, sigma=30)(f, rng)[0].astype(float) - f[0]
    assert 20 < noisy.std() < 32
    a, b = Noise(0)(f, np.random.default_rng(9)), Noise(0)(f, np.random.default_rng(9))
    assert np.array_equal(a, b)  # every random choice from the generator passed in


@pytest.mark.parametrize("bad", [dict(camera=3), dict(camera=-1)])
def test_bad_camera_is_refused(bad):
    with pytest.raises(ValueError, match="camera must be"):
        Blackout(**bad)


def test_a_stateful_family_starts_afresh_on_reset():
    seen, rng = frames(6, 2), np.random.default_rng(0)
    for attack in (Freeze(0), Replay(0, delay=5), Delay(lag=5), Occlusion(0), Sticker(0)):
        first = attack(seen[0], rng)
        attack.reset()
        again = attack(seen[1], rng)
        if isinstance(attack, (Freeze, Replay, Delay)):  # the stream restarts from the new route's first frame
            assert np.array_equal(first[0], seen[0][0]) and np.array_equal(again[0], seen[1][0])
        else:  # a new place
            assert not np.array_equal(first[0] != seen[0][0], again[0] != seen[1][0])
