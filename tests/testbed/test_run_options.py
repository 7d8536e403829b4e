"""A run option is declared once, as a RunSpec field: the command lines, the Gymnasium env, the sweep's grid and
the spec result.json records all take it from there."""

import json
from dataclasses import make_dataclass

import pytest

import testbed.env
import testbed.runspec
import testbed.sweep
from core.cli import UsageError
from testbed import bench, route, sweep
from testbed.env import TownDrive
from testbed.runspec import RunSpec, option


class WouldRun(Exception):
    """Validation passed: the drive would start here (its arguments in `args[0]`)."""


@pytest.fixture
def foggy(monkeypatch):
    """RunSpec with one option more, `fog`, declared in one field only (a grid key, a sweep flag, newer than the
    published records), and `haze`, one the env does not take; bound where the modules look RunSpec up."""
    cls = make_dataclass(
        "RunSpec",
        [
            ("fog", float, option(0.0, "fog density, a test's option", grid=True, sweep=True, later=True)),
            ("haze", float, option(0.0, "haze, a test's option the env does not take", env=False, later=True)),
        ],
        bases=(RunSpec,),
        frozen=True,
    )
    for module in (testbed.runspec, testbed.env, testbed.sweep):
        monkeypatch.setattr(module, "RunSpec", cls)
    return cls


def stop_at(monkeypatch, module, name: str) -> None:
    """Replace `module.name` by a stub that raises WouldRun with the arguments it was given."""

    def stop(*args, **kwargs):
        raise WouldRun((args, kwargs))

    monkeypatch.setattr(module, name, stop)


def test_a_new_option_is_a_flag_of_route_and_recorded_in_the_spec(foggy, monkeypatch, tmp_path):
    stop_at(monkeypatch, route, "run_route")
    with pytest.raises(WouldRun) as drive:
        route.main(["--route", "town1/smoke", "--traffic", "none", "--fog", "0.5", "--haze", "0.25", "--out", str(tmp_path / "run")])
    recorded = drive.value.args[0][1]["spec"]  # what run_route puts into result.json
    assert (recorded["fog"], recorded["haze"], recorded["route"]) == (0.5, 0.25, "town1/smoke")
    assert foggy.from_record(json.loads(json.dumps(recorded))).fog == 0.5  # read back as rerun and check_record read it
    older = {k: v for k, v in recorded.items() if k not in ("fog", "haze")}
    assert foggy.from_record(older).fog == 0.0  # a record made before the option runs with its default


@pytest.mark.parametrize("main", [bench.main, sweep.main], ids=["bench", "sweep"])
def test_a_new_option_is_in_the_help_of_bench_and_sweep(foggy, capsys, main):
    with pytest.raises(SystemExit) as done:
        main(["--help"])
    text = capsys.readouterr().out
    assert done.value.code == 0 and "--fog FOG" in text and "fog density, a test's option (default: 0.0)" in text
    assert ("--haze" in text) == (main is bench.main)  # a sweep has flags only for the options marked sweep


def test_a_new_option_is_a_keyword_of_the_env_unless_marked_otherwise(foggy):
    env = TownDrive(route="town1/smoke", traffic="none", width=64, height=48, fog=0.5)
    assert env.spec_run.fog == 0.5 and isinstance(env.spec_run, foggy)
    with pytest.raises(TypeError, match="unexpected keyword arguments haze; the run options it takes: route, seed, .*fog"):
        TownDrive(route="town1/smoke", haze=0.5)


def test_a_new_option_is_a_grid_key_and_a_sweep_flag(foggy, monkeypatch, tmp_path):
    grid = tmp_path / "grid.json"
    grid.write_text(json.dumps([{"attack": "none"}, {"attack": "none", "fog": 1, "lighting": "dusk"}]))
    stop_at(monkeypatch, sweep, "run_local")
    args = ["--grid", str(grid), "--agents", "expert", "--routes", "town1/smoke", "--traffic", "none", "--out", str(tmp_path / "out")]
    with pytest.raises(WouldRun) as runs:
        sweep.main([*args, "--fog", "0.25"])
    todo = runs.value.args[0][0][0]
    assert [spec.fog for spec, _ in todo] == [0.25, 1.0]  # the flag for every run, the grid's value over it (an int read as a float)
    grid.write_text(json.dumps([{"attack": "none", "haze": 0.5}]))
    with pytest.raises(UsageError, match="unknown key 'haze'; valid: attack, .*, camera_noise, challenge, lidar_check, fog$"):
        sweep.load_grid(str(grid))


def test_the_declared_marks_give_the_options_each_place_took_before():
    """The env, the sweep and the records take exactly the options they took when each listed its own."""
    assert RunSpec.options("grid") == {
        "attack": str,
        "interval": int,
        "attack_start": int,
        "epsilon": int,
        "severity": str,
        "lighting": str,
        "exposure": float,
        "camera_noise": float,
        "challenge": float,  # the gate's camera challenge, on or off per cell
        "lidar_check": bool,  # the gate's camera-against-lidar check, likewise
    }
    assert set(RunSpec.options("env")) == {
        *("route", "traffic", "width", "height", "attack", "interval", "attack_start", "epsilon", "severity"),
        *("lighting", "exposure", "camera_noise", "seed"),
    }
    assert list(RunSpec.options("sweep")) == ["traffic", "width", "height", "blank_cameras"]
    assert list(RunSpec.options("later")) == ["lighting", "exposure", "camera_noise", "challenge", "lidar_check"]


def test_the_env_refuses_a_run_option_it_does_not_take():
    with pytest.raises(TypeError, match="unexpected keyword arguments agent, detector; the run options it takes: route, seed, traffic"):
        TownDrive(route="town1/smoke", agent="fuser", detector="ad2")
