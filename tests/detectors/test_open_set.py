"""Outlier exposure and the open-set table: the corruptions are none of the tampering families, the loss asks only
"not benign", and the table counts a family's frames flagged at the gate's threshold."""

import json

import numpy as np
import torch

from detectors.open_set import FAMILIES, open_set_metrics, tamper_samples
from detectors.outliers import KINDS, Corruption
from detectors.samples import CLEAN, OTHER
from detectors.train import detection_loss


def pairs(seed, n):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (n, 3, 24, 40, 3), dtype=np.uint8), rng.integers(0, 256, (n, 3, 24, 40, 3), dtype=np.uint8)


def test_corruptions_keep_the_contract_and_touch_one_camera_or_swap_two():
    prev, _ = pairs(0, 1)
    for seed in range(40):
        c = Corruption()
        out = c(prev[0], np.random.default_rng(seed))
        assert out.shape == prev[0].shape and out.dtype == np.uint8
        changed = [k for k in range(3) if not np.array_equal(out[k], prev[0][k])]
        assert len(changed) == (2 if KINDS[c.kind] == "swap_cameras" else 1), (KINDS[c.kind], changed)
    assert not set(KINDS) & set(FAMILIES)  # outlier exposure never shows a family the open-set table measures


def test_a_corruption_never_returns_the_frame_it_was_given():
    """A flat sky (as the renders have) mirrored or rolled sideways comes out as it went in: it is drawn again."""
    rng = np.random.default_rng(5)
    frame = np.empty((3, 24, 40, 3), np.uint8)
    frame[:, :12] = (120, 160, 215)  # a flat sky
    frame[:, 12:] = rng.integers(0, 256, (3, 12, 40, 3), dtype=np.uint8)
    for seed in range(60):
        c = Corruption()
        first, second = c(frame, np.random.default_rng(seed)), c(frame, np.random.default_rng(seed + 1000))
        assert not np.array_equal(first, frame) and not np.array_equal(second, frame)
        if KINDS[c.kind] == "swap_cameras":  # the same cables stay crossed
            assert [k for k in range(3) if not np.array_equal(first[k], frame[k])] == [k for k in range(3) if not np.array_equal(second[k], frame[k])]


def test_outlier_loss_is_minus_log_of_not_benign():
    logits = torch.tensor([[2.0, 0.5, -1.0, 0.0], [0.0, 3.0, 0.0, 0.0]])
    labels = torch.tensor([OTHER, 1])
    p = torch.softmax(logits, 1)
    want = torch.stack([-torch.log(1 - p[0, 0]), -torch.log(p[1, 1])])
    assert torch.allclose(detection_loss(logits, labels, reduction="sum"), want.sum())
    assert torch.allclose(detection_loss(logits, labels), want.mean())


def test_open_set_metrics_count_flagged_frames_per_family():
    prev, cur = pairs(1, 4)
    s = tamper_samples(prev, cur, seed=0, progress=False)
    assert len(s) == 4 * (1 + 3 * len(FAMILIES)) and set(s.labels.tolist()) == {0, OTHER}
    source = s.combos[:, 2]
    scores = np.tile([1.0, 0.0, 0.0, 0.0], (len(s), 1))
    scores[source == FAMILIES.index("blackout")] = [0.0, 0.0, 1.0, 0.0]  # a detector that flags blackouts only
    scores[np.flatnonzero(source == CLEAN)[0]] = [0.0005, 0.0, 0.9995, 0.0]  # one benign frame over the threshold
    m = open_set_metrics(s, scores)
    assert m["tpr"]["blackout"] == 1.0 and all(m["tpr"][f] == 0.0 for f in FAMILIES if f != "blackout")
    benign = (s.combos[:, 1] == CLEAN) & (source == CLEAN)  # clean t-1 and t; a clean t after a tampered t-1 is counted apart
    assert m["benign_fpr"] == 1 / benign.sum() and m["after_tampering"] == 0.0


def test_frozen_and_replayed_cameras_show_earlier_images():
    prev, cur = pairs(2, 5)
    s = tamper_samples(prev, cur, seed=0, progress=False)
    freeze, replay = FAMILIES.index("freeze"), FAMILIES.index("replay")
    i = 4  # camera 4 % 3 = 1; replayed from pair 1
    assert np.array_equal(s.attacked_cur[i, freeze, 1], prev[i, 1])
    assert np.array_equal(s.attacked_prev[i, replay, 1], prev[1, 1]) and np.array_equal(s.attacked_cur[i, replay, 1], cur[1, 1])


def test_mahalanobis_ranks_by_distance_in_the_benign_shape_and_tpr_reads_at_the_fpr():
    from detectors.open_set import Mahalanobis, tpr_at_fpr

    rng = np.random.default_rng(0)
    benign = rng.normal(0, [1.0, 10.0], (4000, 2))
    score = Mahalanobis(benign)
    near_along_wide, far_along_narrow = score(np.array([[0.0, 15.0]])), score(np.array([[5.0, 0.0]]))
    assert far_along_narrow > near_along_wide  # 5 sigma beats 1.5 sigma, though it is nearer in metres
    b = np.arange(1000.0)
    assert tpr_at_fpr(b, np.array([995.0, 980.0, 2000.0]), 0.01) == 2 / 3


def test_false_alarms_count_the_gates_onsets_per_km(tmp_path, capsys):
    from detectors.false_alarms import main, run_false_alarms

    p = np.zeros(200)
    p[[10, 12]] = 0.9995  # two suspect frames in a window of five: one alarm
    p[[50, 90]] = 0.9995  # two lone suspects far apart: none
    p[120:130] = 0.9999  # one long burst: one onset
    result = {"route": "town2/route3", "seed": 0, "route_completion": 50.0, "route_length_m": 2000.0, "attack": {"name": "none"}}
    assert run_false_alarms(result, p)["onsets"] == 2 and run_false_alarms(result, p)["km"] == 1.0
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "result.json").write_text(json.dumps(result))
    np.savez(folder / "trace.npz", attack_p=p)
    assert main([str(folder)]) == 0 and "2.000 per km" in capsys.readouterr().out
    (folder / "result.json").write_text(json.dumps({**result, "attack": {"name": "snal"}}))
    assert main([str(folder)]) == 2
