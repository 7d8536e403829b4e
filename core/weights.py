"""Learned plugins' weights (agents, detectors): float16 safetensors with a JSON card beside them, saved
atomically and loaded with one clear line on any problem, naming the command that retrains them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

from core.io import atomic_path, atomic_write_json
from core.plugins import PluginLoadError
from core.provenance import file_digest

LOADER_KEY = "loader"  # the weights file's metadata entry of settings its loader trusts (JSON)


def load_weights(
    model: torch.nn.Module, path: Path, train_command: str, *, error: type[PluginLoadError] = PluginLoadError, new_heads: tuple[str, ...] = ()
) -> dict:
    """Load safetensors weights into `model`; returns the JSON card, with the settings a plugin may trust (e.g. a
    detector's input size) under "loader", read from the weights file itself, so the card's digest covers them.
    Raises `error` with a one-line reason: no file, no card, a card without the file's digest, another file, a
    network that does not match, non-finite values, or a card that disagrees with the file's settings.

    Parameters whose names start with one of `new_heads` may be missing (fine-tuning a model that
    gained a head); every other parameter must be there."""
    if not path.is_file():
        raise error(f"weights file {path} not found; train it with: {train_command}")
    card_path = path.with_suffix(".json")
    if not card_path.is_file():
        raise error(f"weights file {path} has no card {card_path.name} (it says what made the file and holds its sha256); retrain with: {train_command}")
    try:
        card = json.loads(card_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise error(f"weights card {card_path} is not valid JSON ({e}); retrain with: {train_command}") from None
    if not isinstance(card, dict) or not isinstance(card.get("weights_sha256"), str):
        raise error(f"weights card {card_path} holds no weights_sha256 of its file; retrain with: {train_command}")
    if card["weights_sha256"] != file_digest(path):
        raise error(f"weights file {path} is not the one its card {card_path.name} describes (sha256 differs); retrain with: {train_command}")
    try:
        ref = model.state_dict()
        state = {k: v.to(ref[k].dtype) if k in ref else v for k, v in load_file(str(path)).items()}
        missing, unexpected = model.load_state_dict(state, strict=False)
        missing = [k for k in missing if not k.startswith(new_heads)] if new_heads else missing
        if missing or unexpected:
            raise RuntimeError(f"missing {missing[:3]} unexpected {unexpected[:3]}")
        with safe_open(str(path), "pt") as f:
            trusted = json.loads((f.metadata() or {}).get(LOADER_KEY, "{}"))
        if not isinstance(trusted, dict):
            raise ValueError(f"its {LOADER_KEY!r} metadata is not a JSON object")
    except (SafetensorError, RuntimeError, ValueError, OSError) as e:
        reason = str(e).splitlines()[0][:120]
        raise error(f"weights file {path} is corrupt or does not match the model ({reason}); retrain with: {train_command}") from None
    bad = [k for k, v in model.state_dict().items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise error(f"weights file {path} holds non-finite values (in {bad[0]}); retrain with: {train_command}")
    for key, value in trusted.items():
        if key in card and card[key] != value:
            raise error(f"weights card {card_path} says {key} {card[key]!r} but its weights file says {value!r}; retrain with: {train_command}")
    return {**card, LOADER_KEY: trusted}


def learned_file(path: Path) -> dict[str, str]:
    """{path: sha256} of a loaded weights file, for a plugin's `learned_files` (result.json records it)."""
    return {str(path): file_digest(path)}


def save_weights(model: torch.nn.Module, path: Path, card: dict, *, kind: str, loader: dict | None = None) -> None:
    """Weights as float16 safetensors (a few MB) plus a JSON card of the data and settings that made them (atomic).
    `loader` holds the settings a loader needs besides the tensors (e.g. an input size): they go into the weights
    file's own metadata, which the card's sha256 covers, and into the card for people to read."""
    loader = loader or {}
    tensors = {k: (v.detach().half() if v.is_floating_point() else v.detach()).contiguous() for k, v in model.state_dict().items()}
    with atomic_path(path, ".safetensors") as tmp:
        save_file(tensors, tmp, metadata={kind: str(card.get(kind, "")), "dtype": "float16", LOADER_KEY: json.dumps(loader, sort_keys=True)})
    atomic_write_json(path.with_suffix(".json"), {**card, **loader, "weights_sha256": file_digest(path)})


def save_checkpoint(path: Path, model: torch.nn.Module, opt: torch.optim.Optimizer, state: dict) -> None:
    """A training checkpoint (model, optimiser, the trainer's state dict as plain JSON data), written atomically; it
    loads with torch.load(weights_only=True), which unpickles no objects (numpy scalars in the state become floats)."""
    plain = json.loads(json.dumps(state, default=lambda v: v.item() if hasattr(v, "item") else str(v)))
    opt_state = opt.state_dict()
    for group in opt_state["param_groups"]:  # a schedule computed in numpy leaves a numpy scalar as the learning rate
        group.update({k: v.item() for k, v in group.items() if isinstance(v, np.generic)})
    with atomic_path(path, ".pt") as tmp:
        torch.save({"model": model.state_dict(), "opt": opt_state, "state": plain}, tmp)


def resume_checkpoint(path: Path, model: torch.nn.Module, opt: torch.optim.Optimizer) -> dict | None:
    """Load a checkpoint written by save_checkpoint into `model` and `opt`; returns its state (None if there is none)."""
    if not path.exists():
        return None
    saved = torch.load(path, weights_only=True)  # tensors and plain data only: unpickling arbitrary objects would run their code
    model.load_state_dict(saved["model"])
    opt.load_state_dict(saved["opt"])
    return saved["state"]
