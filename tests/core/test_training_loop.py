"""The trainers' shared epoch loop: the budget, resuming from the work folder, exporting the best epoch."""

import operator

import numpy as np
import torch

from core.training_loop import Batches, Budget, Checkpoint, train_loop


def toy_run(work, minutes: float, epochs: int = 3) -> tuple[dict, torch.nn.Module, list[int], bool]:
    """A linear model fitted by the shared loop, each epoch's batches drawn from a seed of the epoch alone."""
    torch.manual_seed(0)
    model = torch.nn.Linear(3, 1)
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    x = torch.from_numpy(np.random.default_rng(1).normal(size=(32, 3)).astype(np.float32))
    y = x @ torch.tensor([[1.0], [-2.0], [0.5]])
    checkpoint = Checkpoint(work, model, opt)
    state = checkpoint.load({"epoch": 0, "elapsed": 0.0, "best": np.inf, "log": []})
    exported = []

    def epoch(k: int) -> dict:
        for i in Batches(np.random.default_rng([0, k]).permutation(32).reshape(4, 8), f"epoch {k + 1}"):
            opt.zero_grad()
            torch.nn.functional.mse_loss(model(x[i]), y[i]).backward()
            opt.step()
        with torch.no_grad():
            return {"val": float(torch.nn.functional.mse_loss(model(x), y))}

    state = train_loop(
        state,
        checkpoint,
        epochs=epochs,
        budget=Budget(minutes, spent=state["elapsed"]),
        epoch=epoch,
        score=lambda e: e["val"],
        better=operator.lt,
        export=lambda state, entry: exported.append(entry["epoch"]),
        describe=lambda e: f"epoch {e['epoch']}: {e['val']:.4f}",
    )
    return state, model, exported, checkpoint.resumed


def test_a_run_stopped_by_its_budget_resumes_and_ends_as_an_uninterrupted_one(tmp_path):
    whole, whole_model, exported, _ = toy_run(tmp_path / "whole", minutes=5)
    assert whole["epoch"] == 3 and exported == [1, 2, 3]  # the loss falls every epoch: each is the best so far
    cut, _, _, resumed = toy_run(tmp_path / "cut", minutes=1e-9)  # a first epoch always starts; the budget stops the next
    assert cut["epoch"] == 1 and not resumed and (tmp_path / "cut" / "log.json").is_file()
    again, again_model, exported, resumed = toy_run(tmp_path / "cut", minutes=5)
    assert resumed and again["epoch"] == 3 and [e["epoch"] for e in again["log"]] == [1, 2, 3] and exported == [2, 3]
    assert all(torch.equal(a, b) for a, b in zip(whole_model.state_dict().values(), again_model.state_dict().values()))


def test_without_lookahead_a_spent_budget_stops_the_epoch_after_the_batch_in_progress():
    spent = Budget(1e-9, lookahead=False)
    assert list(Batches(range(5), "epoch 1", budget=spent)) == [0]
    assert not spent.room_for({"epoch": 0, "elapsed": 0.0, "log": []})
    assert list(Batches(range(5), "epoch 1", budget=Budget(5, lookahead=False))) == [0, 1, 2, 3, 4]
