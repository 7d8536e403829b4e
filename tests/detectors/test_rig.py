"""The rig consistency check: its geometry is the simulator's rig, a rendered frame's overlaps agree, tampering
with one camera breaks them, and a flagged frame's P(benign) falls past the gate's threshold."""

import json
import re

import numpy as np
import pytest

from attacks.tamper import Blackout, Freeze, Sticker
from detectors.rig import FEATURES, FLAGGED_BENIGN, FOV_DEG, GROUPS, SIZE, YAWS_DEG, RigCheck, features, overlap, pair_features
from gate.rule import THRESHOLD
from sim.sensors import CameraConfig


def test_the_check_knows_the_simulators_rig():
    cfg = CameraConfig()
    assert (FOV_DEG, YAWS_DEG, SIZE) == (cfg.fov_deg, cfg.yaws_deg, (cfg.height, cfg.width))
    left, right = overlap(*SIZE, 0), overlap(*SIZE, 2)
    # 40 of the centre's 100 degrees on each side: tan 10 .. tan 50 of the half-width tan 50
    share = (1 - np.tan(np.radians(10)) / np.tan(np.radians(50))) / 2
    assert left.valid[SIZE[0] // 2].mean() == pytest.approx(share, abs=0.02)
    assert left.valid[:, : SIZE[1] // 2].all(0).sum() > 0 and not left.valid[:, -SIZE[1] // 3 :].any()  # the left camera covers the centre's left
    assert np.array_equal(right.valid, left.valid[:, ::-1])


@pytest.fixture(scope="module")
def frames():
    """Two consecutive frames (t-1, t) of the default rig driving town1/smoke's first metres."""
    from sim.sensors import CameraRig
    from worlds.catalog import load_town
    from worlds.routes import load_route
    from worlds.scene import Scene

    route = load_route("town1/smoke")
    scene = Scene(load_town("town1"))
    (x, y), (dx, dy) = route.waypoints[0], route.forward[0]
    yaw = float(np.arctan2(dy, dx))
    try:
        rig = CameraRig(scene, CameraConfig())
        return rig.render(float(x), float(y), yaw), rig.render(float(x + 0.4 * dx), float(y + 0.4 * dy), yaw)
    finally:
        scene.close()


def test_a_rendered_frame_agrees_with_itself_and_tampering_breaks_it(frames):
    prev, cur = frames
    f = pair_features(prev, cur)
    mean = [FEATURES.index(f"{side}_mean") for side in ("left", "right")]
    assert f[mean].max() < 12  # 0-255 units: the renderer's aliasing at edges, no more
    rng = np.random.default_rng(0)
    assert pair_features(prev, Blackout(0)(cur, rng))[mean[0]] > 60
    frozen = Freeze(2)
    frozen(prev, rng)
    moved = pair_features(prev, frozen(cur, rng))[FEATURES.index("right_motion")]
    assert moved > f[FEATURES.index("right_motion")] + 0.3  # the centre moved, the frozen right camera did not


def test_the_fit_flags_the_benign_tail_and_tampering_and_round_trips(frames, tmp_path):
    prev, cur = frames
    rng = np.random.default_rng(1)
    benign = features(np.stack([prev, prev, cur]), np.stack([cur, prev, cur]))
    jittered = benign[rng.integers(0, 3, 400)] * rng.uniform(0.9, 1.1, (400, len(FEATURES)))
    check = RigCheck.fit(jittered, {"command": "test"}, quantile=0.99)
    assert set(check.threshold) == set(GROUPS)
    assert 0.004 <= (check.margin(jittered) >= 1).mean() <= 0.03  # about 1 - quantile per group
    sticker = Sticker(1, size=0.5)
    assert check.margin(features(prev[None], sticker(cur, rng)[None]))[0] > 1
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(check.to_json()))
    again = RigCheck.load(path)
    assert np.array_equal(again.margin(benign), check.margin(benign))


def test_a_flagged_frame_falls_past_the_gates_threshold_and_the_rest_keep_their_scores():
    check = RigCheck(np.zeros(len(FEATURES)), np.ones(len(FEATURES)), {g: 1.0 for g in GROUPS}, {})
    scores = np.array([[0.999999, 1e-7, 5e-7, 4e-7], [0.2, 0.5, 0.2, 0.1]], np.float32)
    out = check.apply(scores, np.array([2.0, 0.5]))
    assert 1 - out[0, 0] >= THRESHOLD and out[0, 0] == pytest.approx(FLAGGED_BENIGN / 2)
    assert out[0].sum() == pytest.approx(1.0) and out[0, 2] > out[0, 3] > out[0, 1]  # the attack classes keep their order
    assert np.array_equal(out[1], scores[1])


def test_a_missing_or_stale_check_says_how_to_refit(tmp_path):
    with pytest.raises(ValueError, match="refit with: python -m detectors.rig_fit"):
        RigCheck.load(tmp_path / "none.json")
    (tmp_path / "old.json").write_text('{"features": ["left_mean"]}')
    with pytest.raises(ValueError, match="other features"):
        RigCheck.load(tmp_path / "old.json")


def test_the_shipped_ad2_flags_a_blackout_its_four_way_head_calls_benign(frames):
    """The left camera black on a rendered frame: the four-way head alone says benign, the shipped check flags it."""
    from detectors.ad2 import AD2

    prev, cur = frames
    black = Blackout(0)(cur, np.random.default_rng(0))
    pairs = np.stack([prev, prev]), np.stack([cur, black])
    _, four_way = AD2(rig=None).predict(*pairs)
    _, shipped = AD2().predict(*pairs)
    assert 1 - four_way[1, 0] < THRESHOLD and 1 - shipped[1, 0] >= THRESHOLD
    assert 1 - shipped[0, 0] < THRESHOLD and np.array_equal(shipped[0], four_way[0])  # the clean frame is left alone


def test_a_far_walker_seen_by_one_view_of_a_standing_car_is_not_a_frozen_camera(frames):
    """A standing car: every camera repeats its frame. A few pixels of the right camera's overlap change (a walker
    one rasteriser draws and the other misses): the centre stood still, but the view did not move, so no motion
    flag; a frozen right camera while the car moves is one."""
    prev, cur = frames
    walker = prev.copy()
    o = overlap(*SIZE, 2)
    ys, xs = np.nonzero(o.valid)
    u, v = int(round(o.map_x[ys[0], xs[0]])), int(round(o.map_y[ys[0], xs[0]]))
    walker[2, v : v + 3, u : u + 2] = 255 - walker[2, v : v + 3, u : u + 2]
    still = pair_features(prev, walker)
    assert still[FEATURES.index("right_mean")] > pair_features(prev, prev)[FEATURES.index("right_mean")]  # inside the overlap
    assert still[FEATURES.index("right_motion_other")] == 0.0 and still[FEATURES.index("right_motion")] == 0.0
    frozen = cur.copy()
    frozen[2] = prev[2]
    moving = pair_features(prev, frozen)
    assert moving[FEATURES.index("right_motion")] >= 0.05 and moving[FEATURES.index("left_motion")] == 0.0


def test_the_shipped_rig_check_passes_its_load_checks():
    check = RigCheck.load()
    assert check.offset.shape == check.scale.shape == (len(FEATURES),) and set(check.threshold) == set(GROUPS)


@pytest.mark.parametrize(
    "damage, mentions",
    [
        (lambda d: d.update(offset=d["offset"][:1]), "'offset' is not 38 finite numbers"),  # once: 4 false alarms on a clean drive
        (lambda d: d.update(scale=d["scale"] + [1.0]), "'scale' is not 38 finite numbers"),
        (lambda d: d["offset"].__setitem__(3, float("nan")), "'offset' is not 38 finite numbers"),
        (lambda d: d["offset"].__setitem__(3, "1.0"), "'offset' is not 38 finite numbers"),
        (lambda d: d["scale"].__setitem__(0, 0.0), "'scale' holds a value <= 0"),
        (lambda d: d["threshold"].pop("motion"), "'threshold' is not one finite number above 0 for each of mean, block, motion"),
        (lambda d: d["threshold"].update(mean=-1.0), "'threshold' is not one finite number above 0"),
        (lambda d: d.update(threshold=[1.0, 1.0, 1.0]), "'threshold' is not one finite number above 0"),
    ],
)
def test_a_damaged_rig_check_is_refused_with_its_refit_command(tmp_path, damage, mentions):
    from detectors.rig import CHECK_FILE, FIT_COMMAND

    d = json.loads(CHECK_FILE.read_text())
    damage(d)
    path = tmp_path / "rig.json"
    path.write_text(json.dumps(d))
    with pytest.raises(ValueError, match=re.escape(mentions)) as e:
        RigCheck.load(path)
    assert str(e.value).endswith(f"refit with: {FIT_COMMAND}") and "\n" not in str(e.value)


def test_a_rig_check_that_is_not_an_object_is_refused(tmp_path):
    path = tmp_path / "rig.json"
    path.write_text("[1]")
    with pytest.raises(ValueError, match="has other features than this version's"):
        RigCheck.load(path)


def test_ad2_with_a_cut_rig_check_does_not_load(tmp_path):
    """The detector refuses the cut file (one line, a DetectorLoadError every CLI reports with exit 2) instead of
    flagging clean frames with it."""
    from detectors import DetectorLoadError
    from detectors.ad2 import AD2
    from detectors.rig import CHECK_FILE

    d = json.loads(CHECK_FILE.read_text())
    path = tmp_path / "rig.json"
    path.write_text(json.dumps({**d, "offset": d["offset"][:1]}))
    with pytest.raises(DetectorLoadError, match="is damaged: its 'offset' is not 38 finite numbers"):
        AD2(rig=path)
