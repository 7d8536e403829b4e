"""Learned weights are checked on load: the network's shapes, finite values, and the card's digest of the file."""
import json

import pytest
import torch
from safetensors.torch import save_file

from testbed.plugins import PluginLoadError
from testbed.weights import load_weights, save_weights


def test_saved_weights_load_and_carry_their_digest(tmp_path):
    net = torch.nn.Linear(3, 2)
    save_weights(net, tmp_path / "w.safetensors", {"model": "x"}, "model")
    card = load_weights(torch.nn.Linear(3, 2), tmp_path / "w.safetensors", "retrain")
    assert card["model"] == "x" and len(card["weights_sha256"]) == 64


def test_random_data_in_a_valid_file_is_noticed(tmp_path):
    # a valid safetensors header with other tensor data: the card's digest no longer matches
    path = tmp_path / "w.safetensors"
    save_weights(torch.nn.Linear(3, 2), path, {}, "model")
    save_file({k: torch.randn_like(v.float()).half() for k, v in torch.nn.Linear(3, 2).state_dict().items()}, str(path))
    with pytest.raises(PluginLoadError, match="not the one its card"):
        load_weights(torch.nn.Linear(3, 2), path, "python -m x.train")


def test_non_finite_weights_and_bad_cards_fail_clearly(tmp_path):
    path = tmp_path / "w.safetensors"
    save_file({"weight": torch.full((2, 3), float("nan")), "bias": torch.zeros(2)}, str(path))
    with pytest.raises(PluginLoadError, match="non-finite values.*retrain with: python -m x.train"):
        load_weights(torch.nn.Linear(3, 2), path, "python -m x.train")
    save_file({"weight": torch.zeros(2, 3), "bias": torch.zeros(2)}, str(path))
    (tmp_path / "w.json").write_text("{not json")
    with pytest.raises(PluginLoadError, match=r"w\.json is not valid JSON"):
        load_weights(torch.nn.Linear(3, 2), path, "python -m x.train")
    (tmp_path / "w.json").write_text(json.dumps({"note": "no digest: user weights"}))
    assert load_weights(torch.nn.Linear(3, 2), path, "python -m x.train") == {"note": "no digest: user weights"}
