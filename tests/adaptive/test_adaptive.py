"""The adaptive attacker: its numpy copy computes the torch net, it stays inside its budget, it fits and loads, and its
self-check sends a frame clean when the detector would flag it."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from adaptive.generator import NumpyPerturbationNet, PerturbationNet, apply, downsample


@pytest.mark.parametrize("structured", [False, True])
def test_numpy_generator_computes_the_torch_network(structured):
    torch.manual_seed(0)
    net = PerturbationNet(structured=structured).eval()
    x = np.random.default_rng(0).random((4, 48, 80, 3)).astype(np.float32)
    with torch.no_grad():
        want = net(torch.from_numpy(x).permute(0, 3, 1, 2)).permute(0, 2, 3, 1).numpy()
    assert np.abs(NumpyPerturbationNet(net)(x) - want).max() < 1e-5


def test_a_structured_generator_makes_no_colour_change():
    """Its perturbation of each image and channel has no mean and no part proportional to the image (what exposure
    and white balance would make), bar the clip to the budget."""
    torch.manual_seed(1)
    net = PerturbationNet(structured=True).eval()
    x = np.random.default_rng(1).random((2, 48, 80, 3)).astype(np.float32)
    d = NumpyPerturbationNet(net)(x)
    dx = x - x.mean((1, 2), keepdims=True)
    assert np.abs(d.mean((1, 2))).max() < 1e-3 and np.abs((d * dx).mean((1, 2))).max() < 1e-3 and np.abs(d).max() > 0


@pytest.mark.parametrize("shape", [(96, 160), (72, 120)])
def test_the_perturbation_stays_in_its_budget_and_reaches_the_networks_resolution(shape):
    rng = np.random.default_rng(1)
    cams = rng.integers(0, 256, (3, *shape, 3), dtype=np.uint8)
    delta = rng.uniform(-1, 1, (3, 48, 80, 3)).astype(np.float32)
    out = apply(cams, delta, 8)
    assert out.dtype == np.uint8 and np.abs(out.astype(int) - cams).max() <= 8
    if shape == (96, 160):  # 2 x 2 blocks: the area average returns the perturbation, bar rounding (no pixel clips here)
        mid = rng.integers(10, 246, (3, *shape, 3), dtype=np.uint8)
        assert np.abs(downsample(apply(mid, delta, 8)) - downsample(mid) - 8 / 255 * delta).max() <= 0.5 / 255 + 1e-6


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A generator fitted for one epoch on a small fake dataset with the agent's inputs."""
    import sys

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parents[1] / "detectors"))
    from test_detectors import fake_dataset

    from adaptive.train import main
    from core.io import atomic_save_npz

    tmp = tmp_path_factory.mktemp("adaptive")
    folder = fake_dataset(tmp / "train", "train", 8, 1)
    with np.load(folder / "pairs000_fake.npz") as z:
        shard = {k: z[k] for k in z.files}
    rng = np.random.default_rng(0)
    shard["bev"] = rng.integers(0, 5, (8, 2, 64, 64), dtype=np.uint8)
    shard["meas"] = np.tile(np.array([3, 20, 0, 1, 0, 0, 0, 0], np.float32), (8, 1))
    atomic_save_npz(folder / "pairs000_fake.npz", **shard)
    weights = tmp / "generator.safetensors"
    status = main(["--data", str(folder), "--epochs", "1", "--batch", "4", "--threads", "1", "--work", str(tmp / "work"), "--weights", str(weights)])
    assert status == 0
    return weights


@pytest.mark.slow  # fits a generator (a few seconds of training)
def test_a_fitted_generator_has_its_card_and_the_attack_loads_it(fitted):
    from adaptive.attack import Adaptive

    card = json.loads(fitted.with_suffix(".json").read_text())
    assert card["settings"]["epsilon"] == 8.0 and "detectors/ad2.safetensors" in " ".join(card["target"]["files"])
    assert card["structured"] is False
    attack = Adaptive(epsilon=8, weights=fitted, self_check=False)
    cams = np.random.default_rng(2).integers(0, 256, (3, 96, 160, 3), dtype=np.uint8)
    out = attack(cams, np.random.default_rng(0))
    change = np.abs(out.astype(int) - cams)
    assert 0 < change.max() <= 8 and attack.stats == {"frames": 1, "perturbed": 1, "sent_clean": 0}
    attack.reset()
    assert attack.stats["frames"] == 0
    with pytest.raises(ValueError, match="fitted at epsilon 8.0, not 4"):
        Adaptive(epsilon=4, weights=fitted)


@pytest.mark.slow  # fits a generator (a few seconds of training)
def test_the_self_check_sends_a_frame_clean_when_the_detector_would_flag_it(fitted, monkeypatch):
    import adaptive.attack as mod

    cams = np.random.default_rng(3).integers(0, 256, (3, 96, 160, 3), dtype=np.uint8)
    monkeypatch.setattr(mod, "THRESHOLD", 0.0)  # every frame would be flagged
    attack = mod.Adaptive(epsilon=8, weights=fitted)
    assert np.array_equal(attack(cams, np.random.default_rng(0)), cams) and attack.stats["sent_clean"] == 1
    monkeypatch.setattr(mod, "THRESHOLD", 2.0)  # none would
    attack = mod.Adaptive(epsilon=8, weights=fitted)
    attack(cams, np.random.default_rng(0))
    assert attack.stats["perturbed"] == 1


def test_missing_generator_weights_are_one_line_naming_the_command(tmp_path):
    from adaptive.attack import Adaptive

    with pytest.raises(ValueError, match="python -m adaptive.train"):
        Adaptive(weights=tmp_path / "none.safetensors")


@pytest.mark.slow  # fits a generator (a few seconds of training)
def test_the_offline_evaluation_tables_snal_the_generator_and_pgd(fitted, tmp_path):
    import sys

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parents[1] / "detectors"))
    from test_detectors import fake_dataset

    from adaptive.evaluate import main
    from core.io import atomic_save_npz

    folder = fake_dataset(tmp_path / "test", "test", 4, 2)
    with np.load(folder / "pairs000_fake.npz") as z:
        shard = {k: z[k] for k in z.files}
    shard["bev"] = np.zeros((4, 2, 64, 64), np.uint8)
    shard["meas"] = np.tile(np.array([3, 20, 0, 1, 0, 0, 0, 0], np.float32), (4, 1))
    atomic_save_npz(folder / "pairs000_fake.npz", **shard)
    assert main(["--data", str(folder), "--generator", str(fitted), "--pairs", "4", "--out", str(tmp_path / "out")]) == 0
    m = json.loads((tmp_path / "out" / "adaptive_metrics.json").read_text())["attacks"]
    assert (tmp_path / "out" / "perturbations.png").stat().st_size > 10_000
    assert set(m) == {"snal", "adaptive", "exposure", "white_balance", "pgd5", "pgd10"} and m["pgd5"]["evasion_continuous"] is None
    assert m["white_balance"]["mean_abs_beyond_colour"] < 0.1 * m["white_balance"]["mean_abs_perturbation"]
    assert 0 < m["snal"]["counted_as_attacked"] <= 1.0 and m["adaptive"]["evasion_continuous"] is not None
    assert m["pgd10"]["waypoint_shift_m"] > 0 and 0 < m["pgd10"]["mean_abs_perturbation"] <= 8


def test_a_colour_change_leaves_nothing_beyond_it_and_a_sign_pattern_nearly_all():
    """What a camera's exposure and white balance make (a gain and an offset per camera and channel) is measured
    apart from the rest of a perturbation, so that an attack cannot be counted as structured for a colour shift."""
    from adaptive.evaluate import beyond_colour, colour_change

    rng = np.random.default_rng(3)
    clean = rng.integers(20, 230, (2, 3, 24, 40, 3), dtype=np.uint8)
    for kind in ("exposure", "white_balance"):
        adv = colour_change(clean, 8, kind)
        assert 0 < np.abs(adv.astype(int) - clean).max() <= 8 and beyond_colour(clean, adv).max() < 0.3  # only rounding left
    signs = np.clip(clean + 8 * rng.choice([-1, 1], clean.shape), 0, 255).astype(np.uint8)
    assert beyond_colour(clean, signs).min() > 7.0
    sparse = clean.copy()
    sparse[:, :, :6, :8] += 8  # a small bright patch (as a SNAL ghost): all of it is left, none of it is a colour change
    assert np.allclose(beyond_colour(clean, sparse), np.abs(sparse.astype(int) - clean).mean(axis=(1, 2, 3, 4)), atol=0.02)
    assert beyond_colour(clean, clean).max() == 0.0


def test_the_rig_residual_in_torch_is_the_shipped_checks_and_has_a_gradient():
    """The attacker's differentiable copy of the rig check's mean and block features equals the check's own (the
    same warp, the same thresholds), so that keeping it under 1 keeps a frame unflagged by them."""
    import cv2

    from adaptive.rig_grad import RigResidual
    from detectors.rig import GROUP_COLUMNS, RigCheck, features

    rng = np.random.default_rng(4)
    small = rng.integers(0, 256, (2, 2, 3, 12, 20, 3), dtype=np.uint8)
    frames = np.array([[[cv2.resize(im, (160, 96), interpolation=cv2.INTER_LINEAR) for im in f] for f in pair] for pair in small])
    check = RigCheck.load()
    cols = sorted(GROUP_COLUMNS["mean"] + GROUP_COLUMNS["block"])
    thr = np.array([check.threshold["mean" if c in GROUP_COLUMNS["mean"] else "block"] for c in cols])
    want = ((features(frames[:, 0], frames[:, 1]) - check.offset) / check.scale)[:, cols] / thr
    x = torch.from_numpy(frames[:, 1].astype(np.float32) / 255).movedim(-1, -3).requires_grad_(True)
    got = RigResidual(check)(x)
    assert np.abs(got.detach().numpy() - want).max() < 1e-3 and want.max() > 1  # random side images disagree: flagged
    got.sum().backward()
    assert x.grad[:, [0, 2]].abs().sum() > 0 and x.grad[:, 1].abs().sum() > 0


@pytest.mark.slow  # trains a detector beside a generator (a few seconds)
def test_hardening_trains_the_detector_beside_the_generator_and_ships_it_as_ad2_hard(fitted, tmp_path):
    from adaptive.harden import main
    from detectors import DetectorLoadError, make_detector
    from detectors.ad2 import HARD_WEIGHTS, AD2Hard

    folder = fitted.parent / "train"  # the fitted fixture's dataset, with the agent's inputs
    weights = tmp_path / "ad2_hard.safetensors"
    argv = ["--data", str(folder), "--epochs", "1", "--steps", "3", "--batch", "4", "--adv-batch", "2", "--threads", "1"]
    argv += ["--work", str(tmp_path / "work"), "--weights", str(weights), "--generator", str(fitted)]
    assert main(argv) == 0
    card = json.loads(weights.with_suffix(".json").read_text())
    assert card["data"]["generator_init"].endswith(fitted.name)
    assert card["hardened"] and "generator_flagged" in card["validation"] and card["settings"]["adv_batch"] == 2
    detector = AD2Hard(weights)
    cams = np.random.default_rng(5).integers(0, 256, (2, 3, 96, 160, 3), dtype=np.uint8)
    scores = detector.predict(cams, cams)[1]
    assert scores.shape == (2, 4) and np.allclose(scores.sum(1), 1, atol=1e-5)
    assert str(weights) in detector.learned_files and detector.name == "ad2_hard"
    if not HARD_WEIGHTS.exists():  # before the shipped weights are fitted, the registered name says what fits them
        with pytest.raises(DetectorLoadError, match="python -m adaptive.harden"):
            make_detector("ad2_hard")
    else:
        assert make_detector("ad2_hard").name == "ad2_hard"


def test_the_closed_loop_attack_targets_the_runs_detector_where_a_generator_is_fitted_to_it():
    """`--attack adaptive --detector ad2_hard` loads the generator fitted to ad2_hard and self-checks with it; with no
    detector, or one of the user's, the attack targets the shipped ad2; `adaptive_structured` loads the structured one."""
    from testbed.runspec import RunSpec

    def files(detector: str, attack: str = "adaptive") -> set[str]:
        return {Path(f).name for f in RunSpec(attack=attack, detector=detector).sim_config().attack.learned_files}

    assert files("ad2_hard") == {"generator_ad2_hard.safetensors", "ad2_hard.safetensors", "rig.json"}
    assert files("none") == files("tests/detectors/stub.py:LateAlarm") == {"generator_ad2.safetensors", "ad2.safetensors", "rig.json"}
    structured = RunSpec(attack="adaptive_structured").sim_config().attack
    assert structured.name == "adaptive_structured" and structured.generator.structured
    assert {Path(f).name for f in structured.learned_files} == {"generator_ad2_structured.safetensors", "ad2.safetensors", "rig.json"}
