"""The route CLI: a user agent's infractions, and one-line errors with exit status 2 on bad input."""

import json
from types import SimpleNamespace

import pytest

from sim.scoring import PENALTY


@pytest.fixture
def route_cli(capsys):
    """`python -m testbed.route --no-progress ARGS...`, run in this process: an object with returncode, stdout, stderr."""
    from testbed import route

    def run(*args: str) -> SimpleNamespace:
        try:
            code = route.main(["--no-progress", *args])
        except SystemExit as stop:  # argparse's own errors exit
            code = stop.code
        out = capsys.readouterr()
        return SimpleNamespace(returncode=code, stdout=out.out, stderr=out.err)

    return run


def error_lines(proc):
    """Every non-empty stderr line."""
    return [l for l in proc.stderr.splitlines() if l.strip()]


def test_a_fresh_process_says_bad_input_in_one_line(cli, tmp_path):
    """In a process of its own, PyBullet's import banner included (worlds.bullet hides it), bad input is one line, exit 2."""
    proc = cli("testbed.route", "--no-progress", "--agent", "nobody", "--out", str(tmp_path / "out"))
    assert proc.returncode == 2 and len(error_lines(proc)) == 1 and "expert" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "args, mentions",
    [
        (["--agent", "nobody"], "expert"),
        (["--agent", "tests/agents/missing.py:Nope"], "not found"),
        (["--agent", "tests/agents/straight.py:Nope"], "no class"),
        (["--route", "town1/route42"], "route0"),
        (["--route", "atlantis/route0"], "town1"),
        (["--traffic", "rush"], "none"),
        (["--seed", "abc"], "int"),
        (["--seed", "-1"], "non-negative"),
        (["--agent", ":"], "unknown agent"),
        (["--agent", "tests/agents/faulty.py:RaisesInInit"], "failed to start: OSError: my model file is missing at"),
        (["--width", "5"], "16..1024"),
    ],
)
def test_bad_input_one_line_exit_2(route_cli, tmp_path, args, mentions):
    out = tmp_path / "out"
    proc = route_cli(*args, "--out", str(out))
    assert proc.returncode == 2
    lines = error_lines(proc)
    assert len(lines) == 1, proc.stderr
    assert mentions in lines[0]
    assert "Traceback" not in proc.stderr
    assert not out.exists() or not any(out.iterdir())


def test_agent_file_with_a_syntax_error(route_cli, tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("class Broken(:\n")
    proc = route_cli("--agent", f"{bad}:Broken", "--out", str(tmp_path / "out"))
    lines = error_lines(proc)
    assert proc.returncode == 2 and len(lines) == 1 and "syntax error at line 1" in lines[0], proc.stderr


def test_unwritable_out(route_cli, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    proc = route_cli("--route", "town1/smoke", "--out", str(blocker / "sub"))
    assert proc.returncode == 2
    lines = error_lines(proc)
    assert len(lines) == 1 and "not writable" in lines[0]


@pytest.mark.slow
def test_user_agent_infractions(route_cli, tmp_path):
    out = tmp_path / "straight"
    small = ("--traffic", "none", "--width", "64", "--height", "48")
    # town3/smoke: straight on through a red light and off the route, which ends the run (on town1/smoke it hits a
    # wall and stands there to the route's timeout)
    proc = route_cli("--agent", "tests/agents/straight.py:Straight", "--route", "town3/smoke", *small, "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    for name in ("result.json", "lane_deviation.png", "trajectory.png", "cameras.png"):
        assert (out / name).stat().st_size > 0
    r = json.loads((out / "result.json").read_text())
    inf = r["infractions"]
    assert r["agent"] == "straight"
    assert len(inf["collisions_layout"]) >= 1 or r["route_deviation"]
    expected = 1.0
    for key, factor in PENALTY.items():
        expected *= factor ** len(inf[key])
    expected *= 1 - r["outside_route_lanes_pct"] / 100
    assert r["infraction_penalty"] == pytest.approx(expected, abs=1e-6)
    assert r["infraction_penalty"] < 1.0
    assert r["route_completion"] < 100.0


@pytest.mark.parametrize(
    "module, args, mentions",
    [
        ("testbed.gallery", ["--route", "town1/smoke", "--frame", "100000"], "--frame must be in 0..2660"),
        ("testbed.gallery", ["--seed", "-1"], "non-negative"),
        ("testbed.bench", ["--width", "0"], "16..1024"),
        ("testbed.bench", ["--seed", "-1"], "non-negative"),
    ],
)
def test_other_commands_bad_input_one_line_exit_2(cli, tmp_path, module, args, mentions):
    proc = cli(module, *args)
    lines = error_lines(proc)
    assert proc.returncode == 2 and len(lines) == 1 and mentions in lines[0], proc.stderr


@pytest.mark.slow
@pytest.mark.parametrize(
    "cls, error, frame",
    [("RaisesInAct", "RuntimeError", 10), ("RaisesInReset", "ValueError", 0), ("ReturnsTuple", "TypeError", 0), ("ReturnsStrings", "TypeError", 0)],
)
def test_faulty_agent_ends_the_route_scored(route_cli, tmp_path, cls, error, frame):
    # the Leaderboard's "Agent crashed": the route ends, is scored on what was driven, and the tool says so
    out = tmp_path / "out"
    proc = route_cli("--agent", f"tests/agents/faulty.py:{cls}", "--route", "town1/smoke", "--traffic", "none", "--out", str(out))
    assert proc.returncode == 1
    r = json.loads((out / "result.json").read_text())
    assert r["status"] == "agent_error" and r["agent_error"]["type"] == error and r["agent_error"]["frame"] == frame
    assert r["frames"] == frame and r["driving_score"] == 0.0
    lines = error_lines(proc)
    assert lines[0].startswith("python -m testbed.route: agent ") and f"failed at frame {frame}" in lines[0]
    if error != "TypeError":  # the user's own frames follow, not the testbed's
        assert "tests/agents/faulty.py" in proc.stderr and "sim/runner.py" not in proc.stderr
    assert "Traceback" not in lines[0]


@pytest.mark.slow
def test_agent_timeout_ends_the_route(route_cli, tmp_path):
    out = tmp_path / "out"
    proc = route_cli("--agent", "tests/agents/faulty.py:Slow", "--route", "town1/smoke", "--traffic", "none", "--agent-timeout", "0.5", "--out", str(out))
    r = json.loads((out / "result.json").read_text())
    assert proc.returncode == 1 and r["status"] == "agent_timeout" and r["agent_error"]["frame"] == 5 and r["frames"] == 5
    assert "0.5 s agent timeout" in error_lines(proc)[0]
