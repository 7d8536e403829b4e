"""A user's fault never crashes the testbed: faulty agents, attacks and detectors end the route with their own status,
a result.json and one line; Ctrl-C ends it as interrupted; bad input is one line and exit 2. Each drive is short: the
fault comes within a few frames of town1/smoke without traffic."""

import json
import re

import numpy as np
import pytest

import testbed.bench
import testbed.route
from sim.faults import PluginFault, checked_cameras, checked_scores

QUICK = ["--no-progress", "--route", "town1/smoke", "--traffic", "none"]


def drive(tmp_path, capsys, *args):
    """testbed.route in this process: (exit status, result.json or None, stderr lines)."""
    out = tmp_path / "out"
    status = testbed.route.main([*QUICK, *args, "--out", str(out)])
    err = [l for l in capsys.readouterr().err.splitlines() if l.strip()]
    result = json.loads((out / "result.json").read_text()) if (out / "result.json").is_file() else None
    return status, result, err


@pytest.mark.slow
@pytest.mark.parametrize(
    "args, status, source, error, frame",
    [
        (["--attack", "tests/attacks/faulty.py:WrongShape", "--attack-start", "3"], "attack_error", "attack", "ValueError", 3),
        (["--attack", "tests/attacks/faulty.py:NaNs"], "attack_error", "attack", "TypeError", 0),  # on the first frame: no snapshot
        (["--attack", "tests/attacks/faulty.py:Raises", "--attack-start", "2"], "attack_error", "attack", "RuntimeError", 2),
        (["--detector", "tests/detectors/faulty.py:RaisesInObserve"], "detector_error", "detector", "RuntimeError", 3),
        (["--detector", "tests/detectors/faulty.py:RaisesInReset"], "detector_error", "detector", "ValueError", 0),
        (["--detector", "tests/detectors/faulty.py:TenScores"], "detector_error", "detector", "ValueError", 0),
        (["--detector", "tests/detectors/faulty.py:RaisesInObserve", "--fallback", "hold"], "detector_error", "detector", "RuntimeError", 3),
        (["--detector", "tests/detectors/faulty.py:TwoScores", "--fallback", "brake"], "detector_error", "detector", "ValueError", 0),
    ],
)
def test_a_faulty_attack_or_detector_ends_the_route_as_its_own_error(tmp_path, capsys, args, status, source, error, frame):
    code, r, err = drive(tmp_path, capsys, "--agent", "expert", *args)
    assert code == 1 and r["status"] == status and r[f"{source}_error"]["type"] == error and r[f"{source}_error"]["frame"] == frame
    assert r["frames"] == frame and err[0].startswith(f"python -m testbed.route: {source} ") and f"failed at frame {frame}" in err[0]
    if ":Raises" in args[1]:  # the user's own traceback follows the line, without the testbed's frames
        assert "tests/" in "\n".join(err[1:]) and "sim/runner.py" not in "\n".join(err[1:])
    else:  # a broken contract: the line alone
        assert len(err) == 1


@pytest.mark.slow
@pytest.mark.parametrize("fallback", ["none", "brake"])
def test_an_agent_that_fails_in_reset_under_a_detector_is_reported_as_the_agents(tmp_path, capsys, fallback):
    code, r, err = drive(tmp_path, capsys, "--agent", "tests/agents/faulty.py:RaisesInReset", "--detector", "ad2", "--fallback", fallback)
    assert code == 1 and r["status"] == "agent_error" and r["agent_error"]["type"] == "ValueError"
    assert r["detection_delay"] == {"bursts": 0, "missed": 0, "mean_frames": None, "max_frames": None} and "no map" in err[0]


@pytest.mark.slow
@pytest.mark.parametrize("cls, error", [("ExitsInAct", "SystemExit"), ("InterruptsInAct", "KeyboardInterrupt")])
def test_user_code_that_exits_or_raises_keyboardinterrupt_is_its_fault(tmp_path, capsys, cls, error):
    code, r, err = drive(tmp_path, capsys, "--agent", f"tests/agents/faulty.py:{cls}")
    assert code == 1 and r["status"] == "agent_error" and r["agent_error"] == {"type": error, "message": "4" if error == "SystemExit" else "", "frame": 3}
    assert err[0].startswith("python -m testbed.route: agent ")


@pytest.mark.slow
@pytest.mark.parametrize("cls, frame", [("CtrlC", 3), ("CtrlCInReset", 0)])
def test_ctrl_c_ends_the_route_scored_and_written(tmp_path, capsys, cls, frame):
    code, r, err = drive(tmp_path, capsys, "--agent", f"tests/agents/faulty.py:{cls}")
    assert code == 130 and r["status"] == "interrupted" and r["frames"] == frame and len(err) == 1 and f"interrupted at frame {frame}" in err[0]


@pytest.mark.parametrize(
    "agent, mentions",
    [
        ("tests/agents/faulty.py:ExitsInInit", "failed to start: SystemExit: 4 at"),
        ("tests/agents/faulty.py:NameRaises", "reading its name raised RuntimeError: no name yet"),
    ],
)
def test_faults_while_loading_are_one_line_exit_2(tmp_path, capsys, agent, mentions):
    code, r, err = drive(tmp_path, capsys, "--agent", agent)
    assert code == 2 and r is None and len(err) == 1 and mentions in err[0]


@pytest.mark.parametrize(
    "source, mentions",
    [
        ("x = 1/0\nclass A:\n    pass\n", "failed to import: ZeroDivisionError: division by zero at"),
        ("import sys\nsys.exit(3)\n", "failed to import: SystemExit: 3"),
        ("class A:\n    pass\n\x00\n", "has a syntax error: source code string cannot contain null bytes"),
    ],
)
def test_modules_that_fail_to_import_are_one_line_exit_2(tmp_path, capsys, source, mentions):
    path = tmp_path / "m.py"
    path.write_text(source)
    for flag in ("--agent", "--attack", "--detector"):
        args = [flag, f"{path}:A"] if flag == "--agent" else ["--agent", "expert", flag, f"{path}:A"]
        code, r, err = drive(tmp_path, capsys, *args)
        assert code == 2 and r is None and len(err) == 1 and mentions in err[0] and "line None" not in err[0], (flag, err)


@pytest.mark.parametrize(
    "args, mentions",
    [
        (["--agent-timeout", "inf"], "--agent-timeout must be 0 (no limit) to 3600 seconds"),
        (["--agent-timeout", "1e300"], "--agent-timeout must be 0"),
        (["--agent-timeout", "nan"], "--agent-timeout must be 0"),
        (["--route", "town1/smoke,,town1/smoke"], "empty entry"),
        (["--route", "town1/smoke,town1/smoke"], "more than once"),
    ],
)
def test_bad_values_are_one_line_exit_2(tmp_path, capsys, args, mentions):
    code, r, err = drive(tmp_path, capsys, "--agent", "expert", *args)
    assert code == 2 and r is None and len(err) == 1 and mentions in err[0]


@pytest.mark.slow
def test_an_agents_name_never_leaves_its_folder(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert testbed.route.main([*QUICK, "--agent", str(testbed.route.Path(__file__).parents[1] / "agents/faulty.py:EvilName")]) == 1
    made = [p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("result.json")]
    assert len(made) == 1 and made[0].startswith("runs/") and made[0].count("/") == 2 and "evil-name" in made[0], made


@pytest.mark.slow
def test_bench_of_a_faulty_agent_says_so_and_exits_1(capsys):
    code = testbed.bench.main(["--agent", "tests/agents/faulty.py:RaisesInAct", "--route", "town1/smoke", "--traffic", "none", "--frames", "50"])
    err = capsys.readouterr()
    assert code == 1 and "agent failed at frame 10 (RuntimeError: my planner broke) after 10 of 50 frames; no timings" in err.err
    assert "ticks/s" not in err.out


@pytest.mark.slow
def test_the_env_validates_as_the_cli_does_and_takes_user_attacks():
    from testbed.env import CameraAttack, TownDrive

    for kwargs, mentions in (
        ({"interval": float("nan")}, "interval must be an integer"),
        ({"interval": 2.5}, "interval must be an integer"),
        ({"traffic": "x"}, "unknown traffic"),
        ({"seed": "abc"}, "seed must be an integer"),
        ({"width": 160.5}, "width must be an integer"),
    ):
        with pytest.raises(ValueError, match=mentions):
            TownDrive(route="town1/smoke", **kwargs)
    env = CameraAttack(TownDrive(route="town1/smoke", traffic="none"), "tests/attacks/blackout.py:BlackoutLeft", interval=2)
    try:
        obs, info = env.reset(seed=0)
        assert info["attacked"] and obs["cameras"][0].max() == 0
        obs, *_, info = env.step([0.0, 0.5, 0.0])
        assert not info["attacked"] and obs["cameras"][0].max() > 0
    finally:
        env.close()


@pytest.mark.parametrize(
    "args, grid",
    [
        (["--seeds", "0,0"], None),
        (["--agents", "expert,expert"], None),
        ([], [{"attack": "esia", "interval": 4}, {"attack": "esia", "interval": 4, "epsilon": 4}]),  # epsilon does not change an ESIA run
    ],
)
def test_a_sweep_that_would_run_one_run_twice_is_refused(tmp_path, capsys, args, grid):
    import testbed.sweep

    if grid is not None:
        (tmp_path / "grid.json").write_text(json.dumps(grid))
        args = [*args, "--grid", str(tmp_path / "grid.json")]
    code = testbed.sweep.main(["--preset", "mini", "--agents", "expert", "--route", "town1/smoke", *args, "--out", str(tmp_path / "sweep")])
    err = [l for l in capsys.readouterr().err.splitlines() if l.strip()]
    assert code == 2 and len(err) == 1 and "would be made twice into one folder" in err[0], err


@pytest.mark.parametrize(
    "value, mentions",
    [
        (np.zeros((3, 10, 160, 3), np.uint8), "shape (3, 10, 160, 3), not (3, 96, 160, 3)"),
        (np.zeros((3, 96, 160, 3)), "float64 cameras, not uint8"),
        (np.full((3, 96, 160, 3), np.nan), "float64 cameras, not uint8"),
        (None, "returned NoneType, not a numpy array"),
        ([[0]], "returned list, not a numpy array"),
    ],
)
def test_each_broken_attack_output_is_named(value, mentions):
    with pytest.raises(PluginFault, match=re.escape(mentions)) as caught:
        checked_cameras(value, np.zeros((3, 96, 160, 3), np.uint8))
    assert caught.value.source == "attack" and caught.value.frames == ""


@pytest.mark.parametrize(
    "value, mentions",
    [
        ("benign", "returned str 'benign', not 4 scores"),
        (np.full(10, 0.1), "shape (10,), not (4,)"),
        (np.array([0.5, 0.5]), "shape (2,), not (4,)"),
        (1.0, "shape (), not (4,)"),
        (np.full(4, np.nan), "not finite probabilities summing to 1"),
        ([0.5, 0.5, 0.5, 0.5], "not finite probabilities summing to 1"),
        ([1.5, -0.5, 0.0, 0.0], "not finite probabilities summing to 1"),
    ],
)
def test_each_broken_detector_output_is_named(value, mentions):
    with pytest.raises(PluginFault, match=re.escape(mentions)) as caught:
        checked_scores(value)
    assert caught.value.source == "detector"
    assert checked_scores([0.25, 0.25, 0.25, 0.25]).shape == (4,)
