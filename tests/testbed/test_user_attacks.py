"""User attacks from a file (`--attack path/to/file.py:Class`) in testbed.route and testbed.sweep --grid, and bad grids."""

import json
from functools import partial

import numpy as np
import pytest

from sim.runner import run_route
from testbed import route as route_cli
from testbed import sweep
from testbed.runspec import RunSpec, build_attack

BLACKOUT = "tests/attacks/blackout.py:BlackoutLeft"


def test_a_user_attack_from_a_file_touches_only_what_it_says():
    attack = build_attack(BLACKOUT)
    cams = np.full((3, 8, 8, 3), 200, np.uint8)
    out = attack(cams, np.random.default_rng(0))
    assert out[0].max() == 0 and np.array_equal(out[1:], cams[1:])


@pytest.mark.slow
def test_route_runs_a_user_attack_and_marks_its_frames(tmp_path, monkeypatch):
    monkeypatch.setattr(route_cli, "run_route", partial(run_route, max_frames=240))  # 80 attacked frames tell as much as the whole route
    out = tmp_path / "run"
    assert (
        route_cli.main(
            ["--agent", "expert", "--route", "town1/smoke", "--traffic", "none", "--attack", BLACKOUT, "--interval", "3", "--width", "64", "--height", "48"]
            + ["--out", str(out), "--no-progress"]
        )
        == 0
    )
    r = json.loads((out / "result.json").read_text())
    assert r["attack"]["name"] == "blackout_left" and r["attack"]["interval"] == 3 and r["frames"] == 240
    assert r["attacked_frames"] == (r["frames"] - 1) // 3 + 1  # observations 0, 3, 6, ... of frames 0 .. frames-1
    with np.load(out / "trace.npz") as t:
        assert np.array_equal(np.flatnonzero(t["attacked"]) % 3, np.full(int(t["attacked"].sum()), 2))  # rows hold frames 1, 2, ...
        sent = t["perturbation"]
        assert (sent[t["attacked"]] > 20).all() and (sent[~t["attacked"]] == 0).all()  # a black left camera: a third of its mean grey
    assert r["attack"]["mean_abs_perturbation"] > 20 and r["attack"]["sent_unchanged"] == 0


@pytest.mark.slow
def test_sweep_grid_with_a_user_attack(tmp_path):
    grid = tmp_path / "grid.json"
    grid.write_text(json.dumps([{"attack": "none"}, {"attack": BLACKOUT, "interval": 2}]))
    out = tmp_path / "sweep"
    small = ["--width", "64", "--height", "48", "--blank-cameras"]  # the expert ignores its cameras: none drawn
    assert sweep.main(["--grid", str(grid), "--agents", "expert", "--route", "town1/smoke", "--traffic", "none", *small, "--out", str(out)]) == 0
    r = json.loads((out / "expert_tests-attacks-blackout.py-BlackoutLeft_d2_64x48_blank_s0" / "result.json").read_text())
    assert r["attack"]["name"] == "blackout_left" and r["attacked_frames"] > 0
    table = (out / "table_blackout_left.md").read_text()
    assert "| blackout_left |" in table and "| none |" in table


@pytest.mark.parametrize(
    "content, mentions",
    [
        ("[", "not valid JSON"),
        ("{}", "non-empty JSON list"),
        ("[]", "non-empty JSON list"),
        ('[{"interval": 2}]', "has no 'attack'"),
        ('[{"attack": "none", "speed": 3}]', "unknown key 'speed'"),
        ('[{"attack": "esia", "interval": "4"}]', "'interval' must be int"),
        ('[{"attack": "tests/attacks/blackout.py:Missing"}]', "has no class 'Missing'"),
        ('[{"attack": "tests/attacks/blackout.py:NotCallable"}]', "is not callable"),
        ('[{"attack": "laser"}]', "unknown attack 'laser'"),
    ],
)
def test_bad_grids_get_one_line_and_exit_2(tmp_path, capsys, content, mentions):
    grid = tmp_path / "grid.json"
    grid.write_text(content)
    assert sweep.main(["--grid", str(grid), "--agents", "expert", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert mentions in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").glob("*/result.json"))


def test_route_rejects_a_bad_user_attack(tmp_path, capsys):
    assert route_cli.main(["--attack", "tests/attacks/nope.py:X", "--out", str(tmp_path / "r")]) == 2
    assert "attack file 'tests/attacks/nope.py' not found" in capsys.readouterr().err
    assert RunSpec(attack=BLACKOUT).sim_config().attack.name == "blackout_left"


def test_the_simulation_resets_a_stateful_attack_at_every_route_start():
    from dataclasses import replace

    from sim.sensors import CameraConfig
    from sim.simulation import SimConfig, Simulation
    from worlds.routes import load_route

    class Counting:
        name = "counting"
        resets = 0

        def reset(self):
            self.resets += 1

        def __call__(self, cameras, rng):
            return cameras

    attack = Counting()
    sim = Simulation(load_route("town1/smoke"), 0, SimConfig(traffic="none", attack=attack, camera=replace(CameraConfig(), width=32, height=24)))
    try:
        sim.reset()
        sim.reset()
    finally:
        sim.close()
    assert attack.resets == 2
