"""Learned weights are checked on load: the network's shapes, finite values, and the card's digest of the file."""

import json

import pytest
import torch
from safetensors.torch import save_file

from core.plugins import PluginLoadError
from core.provenance import file_digest
from core.weights import load_weights, save_weights


def test_saved_weights_load_and_carry_their_digest(tmp_path):
    net = torch.nn.Linear(3, 2)
    save_weights(net, tmp_path / "w.safetensors", {"model": "x"}, kind="model")
    card = load_weights(torch.nn.Linear(3, 2), tmp_path / "w.safetensors", "retrain")
    assert card["model"] == "x" and len(card["weights_sha256"]) == 64


def test_random_data_in_a_valid_file_is_noticed(tmp_path):
    # a valid safetensors header with other tensor data: the card's digest no longer matches
    path = tmp_path / "w.safetensors"
    save_weights(torch.nn.Linear(3, 2), path, {}, kind="model")
    save_file({k: torch.randn_like(v.float()).half() for k, v in torch.nn.Linear(3, 2).state_dict().items()}, str(path))
    with pytest.raises(PluginLoadError, match="not the one its card"):
        load_weights(torch.nn.Linear(3, 2), path, "python -m x.train")


def test_non_finite_weights_and_bad_cards_fail_clearly(tmp_path):
    path = tmp_path / "w.safetensors"
    save_file({"weight": torch.full((2, 3), float("nan")), "bias": torch.zeros(2)}, str(path))
    (tmp_path / "w.json").write_text(json.dumps({"weights_sha256": file_digest(path)}))
    with pytest.raises(PluginLoadError, match="non-finite values.*retrain with: python -m x.train"):
        load_weights(torch.nn.Linear(3, 2), path, "python -m x.train")
    save_file({"weight": torch.zeros(2, 3), "bias": torch.zeros(2)}, str(path))
    (tmp_path / "w.json").write_text("{not json")
    with pytest.raises(PluginLoadError, match=r"w\.json is not valid JSON"):
        load_weights(torch.nn.Linear(3, 2), path, "python -m x.train")
    (tmp_path / "w.json").write_text(json.dumps({"note": "no digest"}))
    with pytest.raises(PluginLoadError, match="holds no weights_sha256"):
        load_weights(torch.nn.Linear(3, 2), path, "python -m x.train")
    (tmp_path / "w.json").unlink()
    with pytest.raises(PluginLoadError, match="has no card w.json"):
        load_weights(torch.nn.Linear(3, 2), path, "python -m x.train")


def test_what_the_loader_trusts_is_in_the_file_its_digest_covers(tmp_path):
    path = tmp_path / "w.safetensors"
    save_weights(torch.nn.Linear(3, 2), path, {"model": "x"}, kind="model", loader={"input_size": [48, 80]})
    card = json.loads((tmp_path / "w.json").read_text())
    assert card["input_size"] == [48, 80] and load_weights(torch.nn.Linear(3, 2), path, "retrain")["loader"] == {"input_size": [48, 80]}
    (tmp_path / "w.json").write_text(json.dumps({**card, "input_size": [2, 3]}))  # an edited card no longer speaks for the file
    with pytest.raises(PluginLoadError, match=r"says input_size \[2, 3\] but its weights file says \[48, 80\]"):
        load_weights(torch.nn.Linear(3, 2), path, "retrain")


def test_the_shipped_detector_refuses_a_corrupt_or_cardless_file(tmp_path):
    import shutil

    from detectors import DetectorLoadError
    from detectors.ad2 import AD2, WEIGHTS

    copy = tmp_path / "ad2.safetensors"
    shutil.copy(WEIGHTS, copy)
    with pytest.raises(DetectorLoadError, match="has no card"):
        AD2(copy)
    shutil.copy(WEIGHTS.with_suffix(".json"), tmp_path / "ad2.json")
    assert AD2(copy).size == (48, 80)
    data = bytearray(copy.read_bytes())
    data[-100] ^= 0xFF  # one flipped byte in the tensors
    copy.write_bytes(bytes(data))
    with pytest.raises(DetectorLoadError, match="sha256 differs"):
        AD2(copy)


def test_checkpoints_load_without_unpickling_objects(tmp_path):
    """A checkpoint's trainer state is plain data, so torch.load(weights_only=True) takes it (numpy scalars become floats,
    in the trainer's state and in the optimiser's learning rate, which a cosine schedule computes in numpy)."""
    import numpy as np

    from core.weights import resume_checkpoint, save_checkpoint

    net = torch.nn.Linear(3, 2)
    opt = torch.optim.AdamW(net.parameters())
    net(torch.randn(4, 3)).sum().backward()
    opt.step()
    opt.param_groups[0]["lr"] = np.float64(1e-3) * 0.5 * (1.0 + np.cos(np.pi / 3))
    save_checkpoint(tmp_path / "c.pt", net, opt, {"epoch": 2, "best": np.inf, "log": [{"loss": np.float32(0.5)}]})
    again = torch.nn.Linear(3, 2)
    again_opt = torch.optim.AdamW(again.parameters())
    state = resume_checkpoint(tmp_path / "c.pt", again, again_opt)
    assert again_opt.param_groups[0]["lr"] == opt.param_groups[0]["lr"] and isinstance(opt.param_groups[0]["lr"], np.float64)
    assert state == {"epoch": 2, "best": float("inf"), "log": [{"loss": 0.5}]} and torch.equal(again.weight, net.weight)
    torch.save({"model": {}, "opt": {}, "state": np.float64(1.0)}, tmp_path / "evil.pt")  # an object weights_only refuses
    with pytest.raises(Exception, match="[Ww]eights only load failed"):
        resume_checkpoint(tmp_path / "evil.pt", again, torch.optim.AdamW(again.parameters()))
