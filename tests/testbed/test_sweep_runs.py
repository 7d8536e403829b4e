"""Sweeps over several routes: a folder per route, a leaderboard row per agent and town group."""

import pytest

SMALL = ("--width", "64", "--height", "48", "--blank-cameras")  # the expert ignores its cameras: none drawn (the run folders' names say so)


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
        "seed1000-smoke/expert_none_64x48_blank_s0",
        "town1-smoke/expert_none_64x48_blank_s0",
    ]
    board = (tmp_path / "leaderboard.md").read_text()
    assert "| expert | town1 | 1 | 1 |" in board and "| expert | held-out | 1 | 1 |" in board
    assert not (tmp_path / "table2_poltergeist.md").exists()
    assert "2 of 2 runs already finished" in cli(*args).stdout
