"""Learned agents: one training step works, weights load from safetensors only, bad weights fail clearly."""

import re
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from agents.collect import label_valid, run_episode
from agents.fuser.agent import Fuser, WaypointController, WeightsError, path_aim
from agents.fuser.model import FuserNet
from agents.inputs import BEV_SIZE, HOLD_M, IMG_H, IMG_W, StillClock, lidar_bev, still_memory
from agents.labels import PATH_STEP, chain_poses, clean_samples, path_labels
from agents.safety.agent import Safety
from agents.safety.controller import safe_speed
from agents.training import TrainSettings, batch_tensors, load_shards, run_training, train_step


def fake_shard(path: Path, n: int, rng) -> None:
    np.savez_compressed(
        path,
        cameras=rng.integers(0, 255, (n, 3, IMG_H, IMG_W, 3), dtype=np.uint8),
        bev=rng.integers(0, 4, (n, 2, BEV_SIZE, BEV_SIZE), dtype=np.uint8),
        meas=rng.normal(size=(n, 8)).astype(np.float32),
        rule=rng.integers(0, 2, (n, 2), dtype=np.uint8),
        density=np.concatenate([rng.integers(0, 2, (n, 1, 20, 20)), rng.normal(size=(n, 2, 20, 20))], axis=1).astype(np.float16),
        control=np.zeros((n, 3), np.float32),
        waypoints=np.cumsum(rng.uniform(0, 2, (n, 4, 2)), axis=1).astype(np.float32),
        valid=np.ones(n, bool),
        frame=np.arange(n),
    )


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    folder = tmp_path_factory.mktemp("demos")
    rng = np.random.default_rng(0)
    for k in range(2):
        fake_shard(folder / f"ep{k:04d}_seed1_route0.npz", 6, rng)
    return folder


@pytest.mark.parametrize("extra", [False, True])
def test_one_training_step_lowers_the_batch_loss(shards, extra):
    torch.manual_seed(0)
    data = load_shards(shards)
    model = FuserNet(extra_heads=extra)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    b = batch_tensors(data, np.arange(8))
    first = train_step(model, opt, b)
    assert np.isfinite(first["total"])
    for _ in range(5):
        last = train_step(model, opt, b)
    assert last["total"] < first["total"]


def quick(**kw) -> TrainSettings:
    """A training run of a few batches."""
    return TrainSettings(**{"minutes": 5, "batch": 4, "seed": 0, "command": "test", **kw})


@pytest.mark.slow  # three training runs, if short ones
def test_training_exports_loadable_safetensors(shards, tmp_path):
    weights = tmp_path / "fuser.safetensors"
    state = run_training(quick(name="fuser", extra_heads=False, data=str(shards), weights=str(weights), work=str(tmp_path / "work"), epochs=1, lr=1e-3))
    assert state["epoch"] == 1 and weights.is_file() and weights.with_suffix(".json").is_file()
    agent = Fuser(weights)
    assert agent.card["agent"] == "fuser"
    # resuming continues from the checkpoint instead of starting over
    state = run_training(quick(name="fuser", extra_heads=False, data=str(shards), weights=str(weights), work=str(tmp_path / "work"), epochs=2, lr=1e-3))
    assert state["epoch"] == 2 and len(state["log"]) == 2
    # safety starts from fuser weights: the shared layers are copied, its extra heads start fresh
    sw = tmp_path / "safety.safetensors"
    run_training(quick(name="safety", extra_heads=True, data=str(shards), weights=str(sw), work=str(tmp_path / "work_s"), epochs=1, lr=1e-3, init=str(weights)))
    safety = Safety(sw)
    assert safety.card["init"]["card"]["agent"] == "fuser" and "rule.weight" in safety.net.state_dict()
    assert "corridor_recall" in safety.card["init"]["val"]  # the init weights' validation: the baseline to beat
    # refitting the density head alone leaves every other tensor (trunk, BatchNorm statistics, driving heads) bit-identical
    dw = tmp_path / "density.safetensors"
    run_training(
        quick(
            name="safety",
            extra_heads=True,
            data=str(shards),
            weights=str(dw),
            work=str(tmp_path / "work_d"),
            epochs=2,
            lr=1e-2,
            init=str(sw),
            density_only=True,
        )
    )
    before, after = load_file(sw), load_file(dw)
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert changed == {"density.weight", "density.bias"}
    assert Safety(dw).card["settings"]["density_only"] is True
    with pytest.raises(ValueError, match="init"):
        run_training(
            quick(name="safety", extra_heads=True, data=str(shards), weights=str(dw), work=str(tmp_path / "work_e"), epochs=1, lr=1e-2, density_only=True)
        )


def test_missing_and_corrupt_weights(tmp_path):
    with pytest.raises(WeightsError, match="python -m agents.fuser.train"):
        Fuser(tmp_path / "none.safetensors")
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x00" * 64)
    with pytest.raises(WeightsError, match="python -m agents.safety.train"):
        Safety(bad)
    # a torch pickle is not accepted: weights load from safetensors only
    pickle = tmp_path / "pickle.safetensors"
    torch.save(FuserNet().state_dict(), pickle)
    with pytest.raises(WeightsError):
        Fuser(pickle)


def test_corrupt_weights_cli_one_line(tmp_path, monkeypatch, capsys):
    from testbed import route

    (tmp_path / "fuser.safetensors").write_bytes(b"not a tensor file")
    monkeypatch.setenv("AD2_WEIGHTS_DIR", str(tmp_path))
    status = route.main(["--agent", "fuser", "--route", "town1/smoke", "--no-progress", "--out", str(tmp_path / "out")])
    lines = [l for l in capsys.readouterr().err.splitlines() if l.strip()]
    assert status == 2 and len(lines) == 1, lines
    assert "python -m agents.fuser.train" in lines[0]
    assert not (tmp_path / "out" / "result.json").exists()


def test_waypoint_controller():
    c = WaypointController()
    straight = np.array([[2.0, 0.0], [4.0, 0.0], [6.0, 0.0], [8.0, 0.0]])
    ctrl = c(straight, speed=2.0)
    assert ctrl.throttle > 0 and ctrl.brake == 0 and abs(ctrl.steer) < 1e-6
    left = np.array([[2.0, 0.5], [4.0, 1.5], [6.0, 3.0], [8.0, 5.0]])
    assert c(left, speed=3.0).steer > 0
    stop = np.zeros((4, 2))
    assert c(stop, speed=3.0).brake == 1.0


def test_safety_controller_brakes_for_objects_ahead():
    wps = np.array([[2.0, 0.0], [4.0, 0.0], [6.0, 0.0], [8.0, 0.0]])
    empty = np.full((3, 20, 20), -10.0)
    v, brake = safe_speed(wps, empty, 4.0, v_max=6.0)
    assert not brake and v == pytest.approx(6.0)
    blocked = empty.copy()
    blocked[0, 4, 10] = 10.0  # an object 4.5 m ahead on the path
    v, brake = safe_speed(wps, blocked, 4.0, v_max=6.0)
    assert brake and v == 0.0
    # the box is swept along the path given: an object in a left bend is only in the way of a car taking it
    s = np.arange(1.0, 11.0)
    bend = np.stack([5 * np.sin(s / 5), 5 - 5 * np.cos(s / 5)], 1)  # radius 5 m
    in_bend = empty.copy()
    in_bend[0, 3, 10 + 1] = 10.0  # cell centre (3.5, 1.5): beside the straight road, on the bend
    assert safe_speed(bend, in_bend, 4.0, v_max=6.0)[1]
    assert not safe_speed(np.stack([s, 0 * s], 1), in_bend, 4.0, v_max=6.0)[1]


def test_lidar_bev_counts_obstacles_only():
    pts = np.array([[5.0, 0.0, 1.0], [5.0, 0.0, 0.05], [5.0, 0.0, 3.0], [100.0, 0.0, 1.0]], np.float32)
    bev = lidar_bev(pts)
    assert bev.sum() == 2 and bev[0].sum() == 1 and bev[1].sum() == 1


def test_sample_weights_oversample_departures_and_turns():
    from agents.training import BLOCKER_WEIGHT, CROSSING_WEIGHT, DEPARTURE_WEIGHT, SHARP_WEIGHT, TURN_WEIGHT, WAIT_WEIGHT, crossing, sample_weights

    wps = np.zeros((5, 4, 2), np.float32)
    wps[:, :, 0] = [2.0, 4.0, 6.0, 8.0]
    path = np.zeros((5, 10, 2), np.float32)
    path[:, :, 0] = np.arange(1.0, 11.0)
    path[2:4, :, 1] = 0.03 * np.arange(1.0, 11.0) ** 2  # the road ahead bends: 3 m to the side at 10 m
    path[4, :, 1] = -0.06 * np.arange(1.0, 11.0) ** 2  # a tight right turn: 6 m to the right
    meas = np.zeros((5, 8), np.float32)
    meas[:, 0] = [0.0, 5.0, 5.0, 0.0, 5.0]  # the first and fourth stand still and will move: departures
    valid = np.ones(5, bool)
    w = sample_weights({"meas": meas, "waypoints": wps, "path": path, "path_valid": valid})
    # the fourth waits at a stop line before the turn: a departure into a turn counts both
    assert w.tolist() == [DEPARTURE_WEIGHT, 1.0, TURN_WEIGHT, DEPARTURE_WEIGHT * TURN_WEIGHT, TURN_WEIGHT * SHARP_WEIGHT]
    valid[[2, 4]] = False
    w = sample_weights({"meas": meas, "waypoints": wps, "path": path, "path_valid": valid})
    assert w[2] == 1.0 and w[4] == 1.0  # no path label, no turn
    density = np.zeros((5, 3, 20, 20), np.float16)
    density[1, 0, 6, 9] = 1.0  # a pedestrian 6 m ahead, half a metre left of the centre line
    density[2, 0, 6, 2] = 1.0  # ... and one 8 m to the side: not in the way
    with_density = {"meas": meas, "waypoints": wps, "path": path, "path_valid": valid, "density": density}
    w2 = sample_weights(with_density, blockers=True)
    assert w2[1] == BLOCKER_WEIGHT * w[1] and w2[2] == w[2] and w2[0] == w[0]
    assert np.array_equal(sample_weights(with_density), w)  # nobody waits: the fuser's weights are the same
    # a walker 4.5 m to the left and 5 m ahead, walking right at 1.3 m/s (towards the centre line): a crossing;
    # the same walker walking away, or one 8 m ahead of the near field's 0-8 m, is not
    density[3, :, 5, 14] = (1.0, 0.0, -1.3)
    density[4, :, 5, 14] = (1.0, 0.0, 1.3)
    density[0, :, 9, 14] = (1.0, 0.0, -1.3)
    w3 = sample_weights(with_density, blockers=True)
    assert w3[3] == CROSSING_WEIGHT * w[3] and w3[4] == w[4] and w3[0] == w[0]
    # standing and staying (the 2-s waypoint under 1 m) with the crossing walker ahead: a wait, for both agents;
    # the same wait with nothing ahead, or while driving, is not
    wps[[3, 1]] = 0.5
    waits = sample_weights(with_density)
    assert waits[3] == WAIT_WEIGHT * TURN_WEIGHT and waits[1] == 1.0  # the second drives at 5 m/s
    assert sample_weights(with_density, blockers=True)[3] == WAIT_WEIGHT * TURN_WEIGHT * CROSSING_WEIGHT
    density[3] = 0.0
    density[3, :, 4, 9] = (1.0, 0.0, 0.0)  # a car standing in the lane ahead: a queue, not a wait for a walker
    assert sample_weights(with_density)[3] == TURN_WEIGHT
    density[3, :, 4, 9] = (1.0, 0.0, -1.0)  # a walker on the zebra 4 m ahead walking away to the right: still in the way
    assert not crossing(density)[3]
    assert sample_weights(with_density)[3] == WAIT_WEIGHT * TURN_WEIGHT


def test_still_clock_remembers_a_stop_until_the_car_has_driven_on():
    t = np.arange(0, 30, 0.1)
    v = np.r_[np.full(30, 5.0), np.zeros(30), np.full(20, 0.5), np.zeros(10), np.full(210, 5.0)]
    m = still_memory(v, t)
    assert np.all(m[:30] == 0)  # never stopped yet
    assert m[59] == pytest.approx(2.9)  # stood 3 s (first still sample counts 0)
    assert np.all(m[60:90] == pytest.approx(2.9))  # rolled 1 m up and stopped 1 s: still the longer stop
    after = np.flatnonzero(m[90:] == 0)[0] * 0.1  # seconds until forgotten at 5 m/s
    assert after == pytest.approx(HOLD_M / 5.0, abs=0.15)
    # from the speedometer alone: an agent's clock gives the same as the replay of its speeds
    clock = StillClock()
    assert np.array_equal(np.array([clock(float(a), float(b)) for a, b in zip(v, t)], np.float32), m)


@pytest.mark.slow
def test_collected_shard_labels_are_the_future_poses(tmp_path):
    """A short recorded episode: 10 Hz samples, and each waypoint label is the later pose in the ego frame."""
    path = tmp_path / "ep0000_town2_route0.npz"
    info = run_episode("town2", 0, 0, noise=0.0, path=str(path), max_seconds=4.0)
    z = np.load(path)
    assert info["samples"] == len(z["frame"]) and np.all(np.diff(z["frame"]) == 2)
    assert z["pose"].shape == (len(z["frame"]), 3) and z["meas"].shape[1] == 8
    i = int(np.flatnonzero(z["valid"])[0])
    j = i + 20 // 2  # the 1.0 s label (20 ticks) is 10 samples later
    (x, y, yaw), (fx, fy, _) = z["pose"][i], z["pose"][j]
    c, s = np.cos(yaw), np.sin(yaw)
    assert np.allclose(z["waypoints"][i, 1], (c * (fx - x) + s * (fy - y), -s * (fx - x) + c * (fy - y)), atol=1e-4)
    assert not z["valid"][-1]  # the last samples have no 2-s future
    # the trajectory chained from the waypoint labels alone (old shards hold no pose) is the true one
    chained = chain_poses(z["waypoints"])
    for a in range(0, len(chained) - 20, 3):
        b = a + 20
        for poses in (chained, z["pose"]):
            (x, y, yaw), (fx, fy, fyaw) = poses[a], poses[b]
            c, s = np.cos(yaw), np.sin(yaw)
            rel = (c * (fx - x) + s * (fy - y), -s * (fx - x) + c * (fy - y), fyaw - yaw)
            if poses is chained:
                want = rel
            else:
                assert np.allclose(rel, want, atol=1e-3)


def test_path_labels_are_points_one_metre_apart_along_the_drive():
    t = np.linspace(0, np.pi / 2, 200)  # a quarter circle of radius 20 m driven at constant speed
    poses = np.stack([20 * np.sin(t), 20 - 20 * np.cos(t), t], 1)
    path, ok = path_labels(poses, np.ones(len(poses), bool))
    assert ok[0] and not ok[-1]  # the end of the drive has no 10 m ahead
    steps = np.linalg.norm(np.diff(np.vstack([[0, 0], path[0]]), axis=0), axis=1)
    assert np.allclose(steps, PATH_STEP, atol=0.02)
    assert np.all(np.diff(path[0][:, 1]) > 0)  # curving left
    ok_in = np.ones(len(poses), bool)
    ok_in[30] = False  # a noise burst ahead spoils the path of the samples before it
    assert not path_labels(poses, ok_in)[1][0]


def test_clean_samples_recover_the_noise_bursts_from_label_validity():
    noisy = np.zeros(1001, bool)
    noisy[300:315] = noisy[400:410] = noisy[700:720] = True  # three steering-noise bursts (ticks), > 2 s apart
    frames = np.arange(0, 1001, 2)
    truth = ~noisy[frames] & (frames + 40 < len(noisy))
    assert np.array_equal(clean_samples(label_valid(frames, noisy)), truth)
    noisy[340:345] = True  # a burst < 2 s after another: the gap between them cannot be told from noise
    clean = clean_samples(label_valid(frames, noisy))
    assert not (clean & noisy[frames]).any() and clean.sum() >= truth.sum() - 45


def test_controller_steers_at_the_path_when_given():
    c = WaypointController()
    wps = np.array([[0.5, 0.0], [1.0, 0.0], [1.5, 0.0], [2.0, 0.0]])  # slow, straight for now ...
    path = np.stack([np.arange(1.0, 11.0), 0.08 * np.arange(1.0, 11.0) ** 2], 1)  # ... but the road bends left
    assert abs(WaypointController()(wps, 1.0).steer) < 1e-6
    assert c(wps, 1.0, path=path).steer > 0.05
    assert np.linalg.norm(path_aim(path, 1.0)) == pytest.approx(3.0, abs=0.15)  # never closer than 3 m
    assert np.linalg.norm(path_aim(path, 8.0)) == pytest.approx(6.0, abs=0.6)  # 0.75 s ahead at 8 m/s


def _drive_right_turn(radius: float = 6.5, speed: float = 3.0) -> float:
    """Closed loop: the controller follows a right-turn arc path from a lane, as the agent would; returns the worst distance off the arc."""
    from sim.planner import to_ego
    from sim.vehicle import VehicleParams, VehicleState, step_vehicle

    p, c = VehicleParams(), WaypointController()
    centre = np.array([0.0, -radius])  # the arc starts at the origin heading +x and turns right
    s = VehicleState(0.0, 0.0, 0.0, speed)
    worst = 0.0
    for _ in range(int(0.5 * np.pi * radius / speed / 0.05)):  # a quarter turn
        ang = np.arctan2(s.y - centre[1], s.x - centre[0]) - np.arange(1.0, 11.0) / radius  # path ahead, 1 m apart
        path = to_ego(centre + radius * np.stack([np.cos(ang), np.sin(ang)], 1), s.x, s.y, s.yaw)
        wps = np.array([[speed * 0.5 * k, 0.0] for k in range(1, 5)])
        ctrl = c(wps, s.speed, path=path)
        s = step_vehicle(s, ctrl.steer, 0.0, 0.0, p)  # hold the speed: steering only
        s = VehicleState(s.x, s.y, s.yaw, speed, s.wheel_angle)
        worst = max(worst, abs(float(np.hypot(s.x - centre[0], s.y - centre[1])) - radius))
    return worst


def test_controller_holds_a_tight_right_turn(monkeypatch):
    import agents.fuser.agent as fa

    assert _drive_right_turn() < 0.3  # follows a 6.5 m corner to within 0.3 m
    monkeypatch.setattr(fa, "STEER_SCALE", 1.0)  # TransFuser's gains on our 45-degree wheel without rescaling ...
    assert _drive_right_turn() > 0.5  # ... run wide even with a perfect path


def test_bad_input_of_the_offline_drivers_one_line_exit_2(tmp_path, capsys):
    import importlib

    data = tmp_path / "demos"
    data.mkdir()
    (data / "ep0000_town2_route0.npz").write_bytes(b"PK\x03\x04 not really a zip archive")
    cases = [
        (("agents.fuser.train", "--data", str(data), "--work", str(tmp_path / "w"), "--weights", str(tmp_path / "w.safetensors")), "is corrupt"),
        (("agents.ghost_bank", "--every", "0", "--out", str(tmp_path / "bank.npz")), "--every must be >= 1"),
        (("agents.safety.train", "--density-only"), "give them with --init"),
        (("agents.safety.misses", "--routes", "town9/route0"), "unknown town"),
        (("agents.safety.misses", "--seeds", "x"), "--seeds must be integers"),
        (("agents.safety.misses", "--weights", str(tmp_path / "none.safetensors")), "is not a file"),
    ]
    for (module, *args), mentions in cases:
        try:  # in this process, through the same main() as python -m MODULE
            status = importlib.import_module(module).main(list(args))
        except SystemExit as e:  # argparse's own errors
            status = e.code
        lines = [l for l in capsys.readouterr().err.splitlines() if l.strip()]
        assert status == 2 and len(lines) == 1 and mentions in lines[0], (module, lines)


def test_validation_reports_the_corridor_recall_of_the_density_head(shards):
    """A head that marks every cell occupied finds every object in the corridor (recall 1) at the label's own
    occupancy rate as precision; one that marks none finds none."""
    from agents.training import corridor, evaluate, near_field

    data = load_shards(shards)
    model = FuserNet(extra_heads=True)
    idx = np.arange(len(data["density"]))
    there = corridor(data["density"][idx, 0].astype(np.float32)) > 0.5
    near = near_field(data["density"][idx, 0].astype(np.float32)) > 0.5
    with torch.no_grad():
        model.density.weight.zero_()
        model.density.bias.fill_(10.0)
        full = evaluate(model, data, idx, 4)
        model.density.bias.fill_(-10.0)
        empty = evaluate(model, data, idx, 4)
    assert full["corridor_recall"] == 1.0 and np.isclose(full["corridor_precision"], there.mean())
    assert empty["corridor_recall"] == 0.0 and "corridor" in empty and np.isfinite(empty["total"])
    assert full["near_recall"] == 1.0 and np.isclose(full["near_precision"], near.mean()) and empty["near_recall"] == 0.0


def test_the_shipped_ghost_bank_passes_its_checks():
    from attacks.snal import GHOST_CLASSES, load_bank

    bank = load_bank()
    assert len(bank) == 160 and {kind for *_, kind in bank} == set(GHOST_CLASSES)
    assert all(rgb.dtype == np.uint8 and rgb.shape[:2] == mask.shape and mask.any() for rgb, mask, _ in bank)


def damaged_banks(tmp_path) -> list[tuple[Path, str]]:
    """Copies of the shipped ghost bank, each damaged one way, with what the refusal says."""
    from attacks.snal import BANK

    whole = BANK.read_bytes()
    with np.load(BANK) as z:
        arrays = {k: z[k] for k in z.files}
    cases = {
        "truncated": (whole[: len(whole) // 2], "cannot be read (File is not a zip file)"),
        "no_rgb7": ({k: v for k, v in arrays.items() if k != "rgb7"}, "its rgb7 is not a uint8 (h, w, 3) image"),
        "cut_mask": ({**arrays, "mask3": arrays["mask3"][:2]}, "its mask3 is not a 0/1 uint8 mask"),
        "grey": ({**arrays, "rgb0": arrays["rgb0"][..., 0]}, "its rgb0 is not a uint8 (h, w, 3) image"),
        "no_count": ({k: v for k, v in arrays.items() if k != "count"}, "its 'count' is not a positive integer"),
        "bad_class": ({**arrays, "classes": np.array(["tree"] * len(arrays["classes"]))}, "its 'classes' is not 160 names of vehicle"),
    }
    out = []
    for name, (content, mentions) in cases.items():
        path = tmp_path / f"{name}.npz"
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            np.savez(path, **content)
        out.append((path, mentions))
    return out


def test_a_damaged_ghost_bank_is_one_line_naming_its_rebuild_command(tmp_path):
    from attacks.snal import GhostBankError, load_bank

    for path, mentions in damaged_banks(tmp_path):
        with pytest.raises(GhostBankError, match=re.escape(mentions)) as e:
            load_bank(path)
        assert str(e.value).startswith(f"ghost bank {path} ") and str(e.value).endswith("rebuild it with: python -m agents.ghost_bank")


def test_a_truncated_ghost_bank_stops_a_snal_run_with_one_line_exit_2(tmp_path, monkeypatch, capsys):
    import attacks.snal
    from testbed import route

    path, _ = damaged_banks(tmp_path)[0]
    monkeypatch.setattr(attacks.snal, "BANK", path)
    status = route.main(["--route", "town1/smoke", "--traffic", "none", "--attack", "snal", "--out", str(tmp_path / "run")])
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    reason = "cannot be read (File is not a zip file); rebuild it with: python -m agents.ghost_bank"
    assert status == 2 and lines == [f"python -m testbed.route: error: ghost bank {path} {reason}"]
    assert not (tmp_path / "run" / "result.json").exists()
