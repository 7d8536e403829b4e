"""Sweeps over agents that fail and over several routes: failed cells are marked and redone, routes get folders."""

import json

import pytest

SMALL = ("--width", "64", "--height", "48")  # the expert ignores its cameras: cheap frames (the size is in the run folders' names)


@pytest.mark.slow
def test_sweep_with_a_crashing_agent_writes_its_tables_and_redoes_only_that_run(cli, tmp_path):
    """An agent that raises at frame 50 fails its runs, the sweep goes on and writes every table (the cell
    marked), lists the failed runs with their messages, and a rerun redoes those runs only."""
    args = (
        "testbed.sweep",
        "--preset",
        "mini",
        "--agents",
        "expert,tests/agents/faulty.py:RaisesAtFrame50",
        "--route",
        "town1/smoke",
        "--traffic",
        "none",
        *SMALL,
        "--out",
        str(tmp_path),
    )
    proc = cli(*args)
    assert proc.returncode == 1, proc.stderr[-2000:]
    failed = [tmp_path / "raises50_none_64x48_s0", tmp_path / "raises50_esia_high_d4_64x48_s0"]
    for folder in failed:
        r = json.loads((folder / "result.json").read_text())
        assert r["status"] == "agent_error" and r["agent_error"]["frame"] == 50
        assert "planner lost at frame 50" in (folder / "error.txt").read_text()
        assert str(folder / "error.txt") in proc.stderr
    assert "2 of 4 runs failed" in proc.stderr
    for table in ("table2_poltergeist", "table3_snal", "table4_esia", "table8_esia_criteria"):
        assert (tmp_path / f"{table}.md").exists()
    table = (tmp_path / "table4_esia.md").read_text()
    assert "(agent_error x1)" in table and "| expert |" in table
    kept = {f: f.stat().st_mtime_ns for f in tmp_path.glob("expert_*/result.json")}
    assert len(kept) == 2 and not list(tmp_path.glob("expert_*/error.txt"))
    proc = cli(*args)
    assert proc.returncode == 1 and "2 of 4 runs already finished" in proc.stdout and "running 2 (2 failed before)" in proc.stdout
    assert {f: f.stat().st_mtime_ns for f in kept} == kept


@pytest.mark.slow
def test_leaderboard_preset_over_routes(cli, tmp_path):
    """The leaderboard preset on two short routes, one of a held-out town: a folder per route, one leaderboard row per
    agent and town group, and a rerun that finds everything done."""
    args = (
        "testbed.sweep",
        "--preset",
        "leaderboard",
        "--agents",
        "expert",
        "--routes",
        "town1/smoke,seed1000/smoke",
        "--seeds",
        "0",
        "--traffic",
        "none",
        *SMALL,
        "--out",
        str(tmp_path),
    )
    proc = cli(*args)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert sorted(p.parent.relative_to(tmp_path).as_posix() for p in tmp_path.glob("*/*/result.json")) == [
        "seed1000-smoke/expert_none_64x48_s0",
        "town1-smoke/expert_none_64x48_s0",
    ]
    board = (tmp_path / "leaderboard.md").read_text()
    assert "| expert | town1 | 1 | 1 |" in board and "| expert | held-out | 1 | 1 |" in board
    assert not (tmp_path / "table2_poltergeist.md").exists()
    assert "2 of 2 runs already finished" in cli(*args).stdout
