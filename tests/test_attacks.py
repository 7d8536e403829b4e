"""Attack contracts (SPEC 7) over many random images and seeds."""
import cv2
import numpy as np
import pytest

from attacks.base import Schedule
from attacks.esia import ESIA
from attacks.poltergeist import Poltergeist


def images(rng, n=3, h=96, w=160):
    base = rng.integers(0, 256, (n, h // 8, w // 8, 3), dtype=np.uint8)
    smooth = np.stack([cv2.resize(b, (w, h), interpolation=cv2.INTER_LINEAR) for b in base])
    return np.clip(smooth.astype(int) + rng.integers(-20, 21, smooth.shape), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("seed", range(5))
def test_poltergeist_identity_and_blur(seed):
    rng = np.random.default_rng(seed)
    cams = images(rng)
    assert np.array_equal(Poltergeist(theta=0, L=0, S=0)(cams, rng), cams)
    out = Poltergeist(theta=20)(cams, rng)
    assert out.shape == cams.shape and out.dtype == np.uint8
    for a, b in zip(cams, out):
        lap = lambda x: cv2.Laplacian(cv2.cvtColor(x, cv2.COLOR_RGB2GRAY), cv2.CV_64F).var()  # noqa: E731
        assert lap(b) < lap(a)


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("severity", ["low", "med", "high"])
def test_esia_touches_only_its_strips(seed, severity):
    cams = images(np.random.default_rng(seed))
    attack = ESIA(severity)
    out = attack(cams, np.random.default_rng(seed))
    strips = [attack.strips(cams.shape[1], np.random.default_rng(seed)) for _ in range(1)]
    # recompute the strips the attack drew, camera by camera, from the same generator
    rng = np.random.default_rng(seed)
    for k in range(3):
        rows = np.zeros(cams.shape[1], bool)
        for a, b in attack.strips(cams.shape[1], rng):
            rows[a:b] = True
        assert np.array_equal(out[k, ~rows], cams[k, ~rows])
        assert not np.array_equal(out[k, rows], cams[k, rows])
    assert len(strips[0]) == {"low": 3, "med": 6, "high": 15}[severity]


def test_schedule():
    s = Schedule(interval=4, start=10)
    assert [f for f in range(40) if s.attacked(f)] == [10, 14, 18, 22, 26, 30, 34, 38]
    assert [f for f in range(5) if Schedule(1, 0).attacked(f)] == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError):
        Schedule(0, 0)


def test_same_seed_same_attack():
    cams = images(np.random.default_rng(3))
    for attack in (ESIA("high"), Poltergeist()):
        a = attack(cams, np.random.default_rng(7))
        b = attack(cams, np.random.default_rng(7))
        assert np.array_equal(a, b)
