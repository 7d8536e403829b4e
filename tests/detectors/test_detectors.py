"""Detectors: AD²'s size and its two forms, the sample layout, a tiny dataset made twice, a training step, bad input."""

import json

import numpy as np
import pytest
import torch

from core.weights import save_weights
from detectors import DetectorLoadError, make_detector
from detectors.ad2 import AD2, AD2Net, parameter_count, to_input
from detectors.samples import ATTACKS, CLEAN, build_samples, combos
from detectors.train import batch_logits
from sim.contracts import DETECTOR_LABELS, Observation


def run_main(main, argv):
    """(exit status, stderr lines) of a command's main() run in-process (argparse's errors exit)."""
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            status = main(argv)
        except SystemExit as e:
            status = e.code
    return status, [l for l in err.getvalue().splitlines() if l.strip()]


def test_ad2_has_about_1_1_million_parameters():
    from detectors.cyberdet import CyberDetNet

    assert 1_000_000 <= parameter_count(AD2Net()) <= 1_200_000
    assert parameter_count(CyberDetNet()) >= 10 * parameter_count(AD2Net())  # the paper: 23.5 M against 1.1 M


def random_cameras(rng, n, h=96, w=160):
    return rng.integers(0, 256, (n, 3, h, w, 3), dtype=np.uint8)


@pytest.fixture
def ad2(tmp_path):
    torch.manual_seed(0)
    net = AD2Net()
    path = tmp_path / "ad2.safetensors"
    save_weights(net, path, {"model": "ad2"}, kind="model", loader={"input_size": [48, 80]})
    return AD2(path)


def test_streaming_equals_the_batch_form(ad2):
    # observe() caches frame t-1's features; its scores must be predict()'s on the same (t-1, t) pairs
    rng = np.random.default_rng(0)
    frames = random_cameras(rng, 4)
    ad2.reset(None, rng)
    streamed = []
    for k, cams in enumerate(frames):
        obs = Observation(cams, np.zeros((0, 3), np.float32), np.zeros(2), 0.0, np.zeros(6), 0.0, np.zeros(2), "follow", k, k * 0.05)
        streamed.append(ad2.observe(obs))
    prev = np.concatenate([frames[:1], frames[:-1]])  # the first frame is paired with itself
    labels, scores = ad2.predict(prev, frames)
    assert scores.shape == (4, len(DETECTOR_LABELS)) and np.allclose(scores.sum(1), 1.0, atol=1e-5)
    assert np.allclose(np.array(streamed), scores, atol=1e-5)
    assert np.array_equal(labels, scores.argmax(1))


def _eval_with_running_stats(net: torch.nn.Module) -> torch.nn.Module:
    """A fresh network in eval mode with BatchNorm statistics far from the identity (so folding them is tested)."""
    g = torch.Generator().manual_seed(3)
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.copy_(torch.rand(m.running_mean.shape, generator=g) * 0.4 - 0.2)
            m.running_var.copy_(torch.rand(m.running_var.shape, generator=g) + 0.5)
            m.weight.data.copy_(torch.rand(m.weight.shape, generator=g) + 0.5)
            m.bias.data.copy_(torch.rand(m.bias.shape, generator=g) * 0.2 - 0.1)
    return net.eval()


def test_numpy_ad2_computes_the_torch_network():
    """The plugin's numpy copy gives the shipped torch network's logits, to float rounding."""
    from detectors.ad2 import NumpyAD2Net, to_array

    det = AD2()
    rng = np.random.default_rng(2)
    prev, cur = random_cameras(rng, 3), random_cameras(rng, 3)
    with torch.no_grad():
        ref = det.net(to_input(prev, det.size), to_input(cur, det.size)).numpy()
    copy = NumpyAD2Net(det.net)
    out = copy.classify(copy.encode(to_array(prev, det.size)), copy.encode(to_array(cur, det.size)))
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, ref, rtol=1e-4, atol=1e-4 * float(np.abs(ref).max()))
    assert np.array_equal(det.predict(prev, cur)[0], ref.argmax(1))


def test_numpy_cyberdet_computes_the_torch_network():
    from core.numpy_nn import ResNet
    from detectors.cyberdet import CyberDetNet, differences, differences_array

    torch.manual_seed(1)
    net = _eval_with_running_stats(CyberDetNet())
    cams = random_cameras(np.random.default_rng(4), 2)
    with torch.no_grad():
        ref = net(differences(cams)).numpy()
    out = ResNet(net.stem, net.layers, net.fc)(differences_array(cams))
    np.testing.assert_allclose(out, ref, rtol=1e-4, atol=1e-4 * float(np.abs(ref).max()))


def test_detectors_infer_without_torchs_kernels(monkeypatch, tmp_path):
    """Closed loop and offline, the detectors never call torch's convolution or matmul kernels (they differ by CPU
    vendor): with those replaced by a function that raises, both still score frames."""
    from detectors.cyberdet import CyberDet, CyberDetNet

    save_weights(CyberDetNet(), tmp_path / "cyberdet.safetensors", {"model": "cyberdet"}, kind="model", loader={"order": 1})
    dets = [AD2(), CyberDet(tmp_path / "cyberdet.safetensors")]

    def forbidden(*args, **kwargs):
        raise AssertionError("torch kernel called at inference")

    for name in ("conv2d", "linear", "layer_norm", "multi_head_attention_forward"):
        monkeypatch.setattr(torch.nn.functional, name, forbidden)
    with pytest.raises(AssertionError, match="torch kernel"):
        dets[0].net.encoder.fc(torch.zeros(1, 128))  # the patch bites where torch would run
    rng = np.random.default_rng(0)
    frames = random_cameras(rng, 2)
    for det in dets:
        det.reset(None, rng)
        obs = Observation(frames[0], np.zeros((0, 3), np.float32), np.zeros(2), 0.0, np.zeros(6), 0.0, np.zeros(2), "follow", 0, 0.0)
        assert np.isclose(det.observe(obs).sum(), 1.0, atol=1e-5)
        assert det.predict(frames, frames)[1].shape == (2, len(DETECTOR_LABELS))


@pytest.mark.golden
def test_shipped_ad2_scores_are_the_golden_bits(golden):
    """The shipped AD²'s scores on fixed frames, streamed and batched, are the committed bits on any x86-64 CPU
    (it infers in numpy; the torch network would give other bits on another CPU vendor)."""
    det = AD2()
    rng = np.random.default_rng(7)
    frames = random_cameras(rng, 4)
    det.reset(None, rng)
    streamed = [
        det.observe(Observation(c, np.zeros((0, 3), np.float32), np.zeros(2), 0.0, np.zeros(6), 0.0, np.zeros(2), "follow", k, 0.05 * k))
        for k, c in enumerate(frames)
    ]
    golden("ad2 scores", "4 random frames, seed 7", *streamed, det.predict(frames[:-1], frames[1:])[1])


def test_missing_weights_one_line(tmp_path):
    with pytest.raises(DetectorLoadError, match="python -m detectors.train --model ad2"):
        AD2(tmp_path / "none.safetensors")
    with pytest.raises(DetectorLoadError, match="unknown detector"):
        make_detector("nobody")


def test_to_input_area_resize_keeps_the_mean():
    x = np.random.default_rng(1).integers(0, 256, (2, 3, 96, 160, 3), dtype=np.uint8)
    full, half = to_input(x), to_input(x, (48, 80))
    assert half.shape == (2, 3, 3, 48, 80)
    assert torch.allclose(full.mean(dim=(-1, -2)), half.mean(dim=(-1, -2)), atol=1e-5)
    odd = to_input(x, (40, 72))  # a size that does not divide the cameras' (other --width / --height): OpenCV's area
    assert odd.shape == (2, 3, 3, 40, 72) and torch.allclose(full.mean(dim=(-1, -2)), odd.mean(dim=(-1, -2)), atol=1e-2)


def test_ad2_watches_cameras_of_another_size():
    """Cameras of another size than AD²'s input (e.g. --width 128 --height 72) are resized, not refused."""
    det = AD2()
    cams = random_cameras(np.random.default_rng(3), 2, h=72, w=128)
    det.reset(None, None)
    obs = Observation(cams[0], np.zeros((0, 3), np.float32), np.zeros(2), 0.0, np.zeros(6), 0.0, np.zeros(2), "follow", 0, 0.0)
    assert np.isclose(det.observe(obs).sum(), 1.0, atol=1e-5) and det.predict(cams, cams)[1].shape == (2, 4)


def test_sample_layout_is_the_papers():
    c = combos(3)
    counts = np.bincount(c[:, 3], minlength=4)
    assert len(c) == 30 and counts.tolist() == [12, 6, 6, 6]  # 4 : 2 : 2 : 2, as 4484 / 2242 x 3
    for _, _prev, cur, label in c:
        assert label == (0 if cur == CLEAN else cur + 1)  # the label is the class at t
    assert sorted({(p, q) for _, p, q, _ in c}) == sorted([(CLEAN, CLEAN)] + [x for k in range(3) for x in ((CLEAN, k), (k, CLEAN), (k, k))])


def test_attacked_frames_are_made_again_bit_for_bit():
    rng = np.random.default_rng(2)
    prev, cur = random_cameras(rng, 2), random_cameras(rng, 2)
    a, b = build_samples(prev, cur, seed=7, progress=False), build_samples(prev, cur, seed=7, progress=False)
    assert np.array_equal(a.attacked_prev, b.attacked_prev) and np.array_equal(a.attacked_cur, b.attacked_cur)
    snal = ATTACKS.index("snal")
    for i, eps in enumerate((4, 8)):  # SNAL alternates its epsilon over the pairs, inside the ball exactly
        d = np.abs(a.attacked_cur[i, snal].astype(int) - cur[i].astype(int))
        assert 0 < d.max() <= eps
    p, q = a.frames(np.arange(len(a)))
    for k, (pair, ps, cs, _) in enumerate(a.combos):
        assert np.array_equal(p[k], prev[pair] if ps == CLEAN else a.attacked_prev[pair, ps])
        assert np.array_equal(q[k], cur[pair] if cs == CLEAN else a.attacked_cur[pair, cs])


def test_batches_carry_their_labels_and_score_in_eval_mode_alone():
    """A batch's logits in eval mode do not depend on what else is in the batch (no BatchNorm statistics leak)."""
    rng = np.random.default_rng(3)
    s = build_samples(random_cameras(rng, 2), random_cameras(rng, 2), seed=1, progress=False)
    net = AD2Net().eval()
    idx = np.arange(len(s))
    with torch.no_grad():
        logits, labels = batch_logits("ad2", net, s, idx, (48, 80))
        alone = torch.cat([batch_logits("ad2", net, s, idx[i : i + 1], (48, 80))[0] for i in range(len(idx))])
    assert labels.tolist() == s.labels.tolist()
    assert torch.allclose(logits, alone, atol=1e-4)


@pytest.mark.slow  # a training run, if a short one
def test_one_training_step_lowers_the_loss():
    rng = np.random.default_rng(4)
    s = build_samples(random_cameras(rng, 2, 48, 80), random_cameras(rng, 2, 48, 80), seed=1, progress=False)
    torch.manual_seed(0)
    net = AD2Net()
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3)
    losses = []
    for _ in range(3):
        net.train()
        loss = torch.nn.functional.cross_entropy(*batch_logits("ad2", net, s, np.arange(len(s)), None))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0]


@pytest.mark.slow
def test_tiny_dataset_same_seed_same_pairs(tmp_path):
    from detectors.dataset import main

    runs = []
    for name in ("a", "b"):
        out = tmp_path / name
        assert main(["--split", "test", "--scale", "0.005", "--workers", "1", "--out", str(out)]) == 0
        runs.append(out)
    meta = json.loads((runs[0] / "meta.json").read_text())
    assert meta["pairs"] == 2 and meta["samples"] == 20 and meta["shards"] == ["pairs000_town1_route0.npz"]
    with np.load(runs[0] / meta["shards"][0]) as a, np.load(runs[1] / meta["shards"][0]) as b:
        assert a["prev"].shape == (2, 3, 96, 160, 3)
        for key in ("prev", "cur", "frame"):
            assert a[key].tobytes() == b[key].tobytes()
        assert np.array_equal(a["frame"], [20, 40])  # one pair per simulated second
        assert not np.array_equal(a["prev"], a["cur"])  # t-1 and t are different frames


@pytest.mark.parametrize(
    "args, mentions",
    [
        (["--split", "train", "--scale", "0"], "(0, 4]"),
        (["--split", "train", "--scale", "4.5"], "(0, 4]"),
        (["--split", "train", "--town", "town1"], "cannot make the train split"),
        (["--split", "test", "--town", "town2"], "cannot make the test split"),
        (["--split", "valid"], "invalid choice"),
    ],
)
def test_dataset_bad_input_one_line_exit_2(tmp_path, args, mentions):
    from detectors.dataset import main

    status, lines = run_main(main, [*args, "--out", str(tmp_path / "out")])
    assert status == 2 and len(lines) == 1 and mentions in lines[0], lines
    assert not (tmp_path / "out" / "meta.json").exists()


@pytest.mark.parametrize(
    "args, mentions",
    [
        (["--data", "/nonexistent/data"], "not a detection dataset"),
        (["--model", "resnet"], "invalid choice"),
        (["--input-size", "big"], "HEIGHTxWIDTH"),
    ],
)
def test_train_bad_input_one_line_exit_2(tmp_path, args, mentions):
    from detectors.train import main

    status, lines = run_main(main, [*args, "--work", str(tmp_path / "work"), "--weights", str(tmp_path / "w.safetensors")])
    assert status == 2 and len(lines) == 1 and mentions in lines[0], lines
    assert not (tmp_path / "w.safetensors").exists()


class SaysESIA:
    """A detector that calls every frame ESIA (for the closed-loop plumbing)."""

    name = "says-esia"

    def reset(self, route, rng):
        self.seen = []

    def observe(self, obs):
        self.seen.append(obs.frame)
        return np.array([0.1, 0.0, 0.0, 0.9])

    def predict(self, prev, cur):
        return np.full(len(cur), 3), np.tile([0.1, 0.0, 0.0, 0.9], (len(cur), 1))


@pytest.mark.slow
def test_detector_watches_every_frame_in_closed_loop(smoke):
    from agents.expert import Expert
    from gate.rule import GATE_RULE
    from sim.runner import run_route
    from sim.simulation import SimConfig

    det = SaysESIA()
    log = run_route(Expert(), smoke, seed=0, config=SimConfig(traffic="none"), progress=False, max_frames=30, detector=det, watch_rule=GATE_RULE)
    r = log.result
    assert det.seen == list(range(30))  # frames 0..29 (frame 30's observation comes after the last control)
    assert r["detector"] == "says-esia" and r["alarms"] == [{"first": 0, "last": 29, "label": "esia", "score": 0.9}]
    assert log.trace["detector_label"].tolist() == [3] * 29 + [-1]
    assert r["ms_per_stage"]["detector"] >= 0.0
    assert r["fallback"] == "none" and r["fallback_frames"] == 0
    assert r["detection_delay"]["bursts"] == 0 and r["false_alarms_per_km"] > 0  # one alarm onset, nothing attacked


def test_precise_bn_makes_eval_mode_match_the_batch_statistics():
    from detectors.train import precise_bn

    rng = np.random.default_rng(6)
    s = build_samples(random_cameras(rng, 2), random_cameras(rng, 2), seed=1, progress=False)
    torch.manual_seed(0)
    net = AD2Net()
    idx = np.arange(len(s))
    with torch.no_grad():
        net.train()
        batch_stats = batch_logits("ad2", net, s, idx, (48, 80))[0]
        net.eval()
        moving = batch_logits("ad2", net, s, idx, (48, 80))[0]  # fresh running statistics (0, 1): far off
        precise_bn("ad2", net, s, idx, size=(48, 80), batch=len(idx), rng=np.random.default_rng(0), batches=1)
        net.eval()
        precise = batch_logits("ad2", net, s, idx, (48, 80))[0]
    assert torch.allclose(precise, batch_stats, atol=1e-3) and not torch.allclose(moving, batch_stats, atol=1e-3)


def test_cosine_learning_rate_decays_from_lr_to_zero():
    from detectors.train import cosine_lr

    lrs = [cosine_lr(1e-4, e, 10) for e in range(11)]
    assert lrs[0] == 1e-4 and lrs[-1] < 1e-12 and all(a > b for a, b in zip(lrs, lrs[1:]))


def fake_dataset(folder, split, n_pairs, seed):
    """A dataset folder in detectors.dataset's layout, with smooth random frames instead of a drive."""
    import cv2

    from core.io import atomic_save_npz, atomic_write_json

    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (n_pairs, 2, 3, 12, 20, 3), dtype=np.uint8)
    big = np.array([[[cv2.resize(img, (160, 96), interpolation=cv2.INTER_LINEAR) for img in f] for f in pair] for pair in small])
    folder.mkdir(parents=True)
    frames = np.arange(1, n_pairs + 1) * 20
    atomic_save_npz(folder / "pairs000_fake.npz", prev=big[:, 0], cur=big[:, 1], frame=frames, route=np.array("fake"), seed=np.array(seed))
    atomic_write_json(folder / "meta.json", {"split": split, "pairs": n_pairs, "samples": 10 * n_pairs, "seed": seed, "shards": ["pairs000_fake.npz"]})
    return folder


def test_baselines_fit_and_predict(tmp_path):
    from detectors.baselines import LAP4, KernelPCADetector
    from detectors.dataset import load_samples
    from detectors.evaluate import frames_t

    s = load_samples(fake_dataset(tmp_path / "train", "train", 6, 1), progress=False)
    frames, labels, weights, index = frames_t(s)
    assert len(frames) == 4 * 6 and weights.sum() == len(s) and np.array_equal(labels[index], s.labels)
    for model in (LAP4(), KernelPCADetector(False), KernelPCADetector(True)):
        proba = model.fit(frames, labels, clean=s.cur, weights=weights).predict_proba(frames)
        assert proba.shape == (len(frames), 4) and np.allclose(proba.sum(1), 1.0)
    assert (LAP4().fit(frames, labels).predict_proba(frames).argmax(1)[labels == 1] == 1).mean() > 0.5  # blur lowers the Laplacian's variance


@pytest.mark.slow
def test_evaluate_writes_tables_and_metrics(tmp_path):
    test, train = fake_dataset(tmp_path / "test", "test", 3, 2), fake_dataset(tmp_path / "train", "train", 4, 3)
    from detectors.cyberdet import CyberDetNet

    save_weights(AD2Net(), tmp_path / "ad2.safetensors", {"model": "ad2"}, kind="model", loader={"input_size": [48, 80]})
    save_weights(CyberDetNet(), tmp_path / "cyberdet.safetensors", {"model": "cyberdet"}, kind="model", loader={"order": 1})
    out = tmp_path / "eval"
    from detectors.evaluate import main

    assert main(["--data", str(test), "--train-data", str(train), "--weights-dir", str(tmp_path), "--unseen", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"ad2", "cyberdet", "lap4", "cop", "corp"}
    for m in metrics.values():
        assert 0.0 <= m["accuracy"] <= 1.0 and m["parameters"] > 0 and m["ms_per_instance"] > 0
        assert set(m["per_class"]) == set(DETECTOR_LABELS) and set(m["per_class"]["snal"]) == {"auc", "tpr", "fpr"}
    assert metrics["ad2"]["parameters"] == parameter_count(AD2Net())
    table5 = (out / "table5.md").read_text()
    assert "| AD² | " in table5 and "| CoP | 0" in table5 and " / 0.402 |" in table5 and " / 0.981 |" in table5  # the paper's beside ours
    assert "| CyberDet | 12.607 / 23.5 |" in (out / "table6.md").read_text()
    assert (out / "table6.md").exists() and (out / "unseen_table5.md").exists() and (out / "unseen_metrics.json").exists()
    for png in ("roc.png", "confusion.png", "tsne_kpca.png"):
        assert (out / png).stat().st_size > 10_000


def test_evaluate_bad_input_one_line_exit_2(capsys, tmp_path):
    from detectors.evaluate import main

    test = fake_dataset(tmp_path / "test", "test", 1, 2)
    cases = (
        (["--models", "resnet"], "unknown model"),
        (["--data", str(tmp_path / "none")], "not a detection dataset"),
        (["--models", "ad2,cyberdet", "--data", str(test), "--weights-dir", str(tmp_path)], "no weights for ad2"),  # before the samples load
    )
    for args, mentions in cases:
        status = main([*args, "--out", str(tmp_path / "out")])
        lines = [l for l in capsys.readouterr().err.splitlines() if l.strip()]
        assert status == 2 and len(lines) == 1 and mentions in lines[0], lines


@pytest.mark.slow  # a training run, if a short one
def test_one_cyberdet_step_lowers_the_loss():
    from detectors.cyberdet import CyberDetNet

    rng = np.random.default_rng(5)
    s = build_samples(random_cameras(rng, 2, 48, 80), random_cameras(rng, 2, 48, 80), seed=1, progress=False)  # it pools globally: any size
    torch.manual_seed(0)
    net = CyberDetNet()
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
    losses = []
    for _ in range(4):
        net.train()
        logits, labels = batch_logits("cyberdet", net, s, np.arange(len(s)), None)
        assert labels.tolist() == s.labels.tolist()
        loss = torch.nn.functional.cross_entropy(logits, labels)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0]


@pytest.mark.slow
def test_the_datasets_clock_sees_what_the_agents_own_clock_sees():
    """The dataset keeps the agent's measurements at t from a clock kept beside the agent's: it must be fed the same
    (speed, time) as the agent feeds its own, frame for frame."""
    from agents.inputs import StillClock
    from agents.registry import load_agent
    from sim.simulation import SimConfig, Simulation
    from worlds.routes import load_route

    route = load_route("town1/smoke")
    sim = Simulation(route, 2, SimConfig(traffic="light"))
    agent = load_agent("fuser")
    agent.reset(route, np.random.default_rng(0))
    calls, own = [], agent.clock
    agent.clock = lambda speed, time: calls.append((speed, time)) or own(speed, time)
    shadow, fed = StillClock(), []
    try:
        obs = sim.reset()
        fed.append((obs.speed, obs.time))
        shadow(obs.speed, obs.time)
        for _ in range(60):
            obs = sim.step(agent.act(obs))
            fed.append((obs.speed, obs.time))
            shadow(obs.speed, obs.time)
    finally:
        sim.close()
    assert calls == fed[: len(calls)] and len(calls) == 60
