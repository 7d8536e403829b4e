"""Attack contracts over many random images and seeds."""

import cv2
import numpy as np
import pytest

from attacks.esia import ESIA
from attacks.poltergeist import Poltergeist
from sim.contracts import Schedule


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


def fake_bank(rng, n=6):
    bank = []
    for _ in range(n):
        h, w = int(rng.integers(8, 30)), int(rng.integers(8, 30))
        rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        yy, xx = np.mgrid[0:h, 0:w]
        mask = ((yy - h / 2) ** 2 / (h / 2) ** 2 + (xx - w / 2) ** 2 / (w / 2) ** 2) < 1
        bank.append((rgb, mask, "vehicle"))
    return bank


@pytest.mark.parametrize("seed", range(20))
@pytest.mark.parametrize("eps", [4, 8])
def test_snal_stays_inside_the_epsilon_ball(seed, eps):
    from attacks.snal import SNAL

    rng = np.random.default_rng(seed)
    cams = images(rng)
    attack = SNAL(epsilon=eps, bank=fake_bank(rng))
    out = attack(cams, np.random.default_rng(seed))
    diff = np.abs(out.astype(int) - cams.astype(int))
    assert diff.max() <= eps
    assert diff.max() > 0  # ghosts were placed
    # pixels outside the pasted ghosts revert to the original: most of the image is untouched
    assert (diff.reshape(3, -1, 3).max(axis=2) == 0).mean() > 0.5


def test_snal_fills_the_reference_tile_grid():
    """Ghost texture lands on many of the H // 5 tiles (the reference's grid), never past the last whole tile."""
    from attacks.snal import KEEP, SNAL

    rng = np.random.default_rng(3)
    cams = images(rng)
    out = SNAL(epsilon=8, bank=fake_bank(rng))(cams, np.random.default_rng(4))
    changed = np.abs(out.astype(int) - cams.astype(int)).max(axis=3) > 0  # (3, 96, 160)
    t = 96 // 5
    tiles = changed[:, : 5 * t, : (160 // t) * t].reshape(3, 5, t, 160 // t, t).any(axis=(2, 4))
    assert 0.5 * KEEP < tiles.mean() < 1.5 * KEEP  # about KEEP of the 5 x 8 tiles carry ghosts
    assert not changed[:, :, (160 // t) * t :].any() and not changed[:, 5 * t :].any()


def test_snal_extreme_images_still_bounded():
    from attacks.snal import SNAL

    rng = np.random.default_rng(0)
    for value in (0, 255):
        cams = np.full((3, 96, 160, 3), value, np.uint8)
        out = SNAL(epsilon=8, bank=fake_bank(rng))(cams, rng)
        assert np.abs(out.astype(int) - value).max() <= 8


@pytest.mark.slow
def test_attack_touches_cameras_only_in_closed_loop():
    from agents.expert import Expert
    from sim.contracts import Schedule
    from sim.simulation import SimConfig, Simulation
    from worlds.routes import load_route

    route = load_route("town1/smoke")
    runs = []
    for attack in (None, ESIA("high")):
        sim = Simulation(route, seed=1, config=SimConfig(traffic="light", attack=attack, schedule=Schedule(2, 5)))
        expert = Expert()
        expert.reset(route, np.random.default_rng(0))
        obs = sim.reset()
        seen = []
        for _ in range(60):
            obs = sim.step(expert.act(obs, sim.world_view()))
            seen.append(obs)
        runs.append((seen, list(sim.attacked)))
        sim.close()
    (clean, _), (hit, flags) = runs
    assert [f for f, a in enumerate(flags) if a] == list(range(5, 61, 2))
    for a, b in zip(clean, hit):
        for field in ("lidar", "gnss", "imu"):
            assert getattr(a, field).tobytes() == getattr(b, field).tobytes()
        assert a.speed == b.speed and a.compass == b.compass
        assert np.array_equal(a.cameras, b.cameras) != flags[b.frame]
