"""A two-configuration mini sweep writes the paper's tables and figure, and resumes without redoing runs."""

import json
import os

import pytest

SMALL = ("--width", "64", "--height", "48")  # the expert ignores its cameras: cheap frames (the size is in the run folders' names)


@pytest.mark.slow
def test_mini_sweep_tables_and_resume(cli, tmp_path):
    def sweep(out):
        return cli("testbed.sweep", "--preset", "mini", "--agents", "expert", "--route", "town1/smoke", "--traffic", "none", *SMALL, "--out", str(out))

    proc = sweep(tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "running 2" in proc.stdout
    table = (tmp_path / "table4_esia.md").read_text()
    assert "| Agent |" in table and table.count("\n") >= 4  # header, rule, the no-attack row and the ESIA row
    csv = (tmp_path / "table8_esia_criteria.csv").read_text().splitlines()
    assert csv[0].startswith("Agent,Config,Seed,Route Completion Test")
    assert (tmp_path / "figure4_lane_deviation.png").stat().st_size > 10_000
    r = json.loads((tmp_path / "expert_esia_high_d4_64x48_s0" / "result.json").read_text())
    assert r["attack"]["name"] == "esia" and r["attacked_frames"] > 0
    # break one run: the rerun redoes only that one
    (tmp_path / "expert_none_64x48_s0" / "result.json").unlink()
    proc = sweep(tmp_path)
    assert proc.returncode == 0 and "1 of 2 runs already finished" in proc.stdout and "running 1" in proc.stdout
    # gated: the two ungated runs are reused, the two gated ones run, and the with/without table and chart appear
    proc = cli(
        "testbed.sweep",
        "--preset",
        "mini",
        "--agents",
        "expert",
        "--route",
        "town1/smoke",
        "--traffic",
        "none",
        *SMALL,
        "--out",
        str(tmp_path),
        "--detector",
        "tests/detectors/stub.py:LateAlarm",
        "--fallback",
        "brake",
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "2 of 4 runs already finished" in proc.stdout and "running 2" in proc.stdout
    g = json.loads((tmp_path / "expert-tests-detectors-stub.py-LateAlarm-brake_none_64x48_s0" / "result.json").read_text())
    assert g["agent"] == "expert" and g["fallback"] == "brake" and g["fallback_frames"] > 40 and g["false_alarms_per_km"] > 0
    rows = (tmp_path / "gate_brake.csv").read_text().splitlines()
    assert rows[0].startswith("Agent,Config,DS,DS gated,P,P gated,R,R gated,Collisions,Collisions gated") and len(rows) == 3
    assert "esia high d=4" in rows[2] and (tmp_path / "gate_brake_ds.png").stat().st_size > 10_000
    assert (tmp_path / "table4_esia.md").read_text().count("\n") == table.count("\n")  # the paper's tables keep the agent on its own


@pytest.mark.parametrize(
    "args, mentions",
    [
        (["--seeds", "abc"], "--seeds"),
        (["--seeds", "-1"], "--seeds"),
        (["--agents", ","], "--agents names no agent"),
        (["--intervals", "0"], "--intervals"),
        (["--intervals", "x"], "--intervals"),
        (["--fallback", "brake"], "--detector"),
    ],
)
def test_sweep_bad_input_one_line_exit_2(capsys, tmp_path, args, mentions):
    from testbed.sweep import main

    status = main([*args, "--out", str(tmp_path / "sweep")])
    lines = [l for l in capsys.readouterr().err.splitlines() if l.strip()]
    assert status == 2 and len(lines) == 1 and mentions in lines[0], lines


def test_run_folders_are_slugs_and_truncated_results_are_unfinished(tmp_path):
    from testbed.runspec import RunSpec
    from testbed.sweep import finished, run_name

    name = run_name(RunSpec(agent="/abs/path/agent.py:Agent", attack="snal", epsilon=4, interval=11, seed=2))
    assert "/" not in name and name == "abs-path-agent.py-Agent_snal_eps4_d11_s2"
    assert run_name(RunSpec(agent="x.py:Mine"), agent_name="mine") == "mine_none_s0"
    (tmp_path / "result.json").write_text('{"agent": "fu')  # cut short by a kill
    assert not finished(tmp_path)
    (tmp_path / "result.json").write_text('{"agent": "fuser"}')
    assert finished(tmp_path)


def test_a_crashed_worker_leaves_its_message_and_is_redone(tmp_path):
    from testbed.runspec import RunSpec
    from testbed.sweep import failed, run_one, to_run

    folder = tmp_path / "run"
    with pytest.raises(ValueError):
        run_one(RunSpec(route="town1/nowhere"), str(folder))
    assert "town1/nowhere" in (folder / "error.txt").read_text() and failed(folder) and to_run(folder)


def test_stale_temporaries_are_removed(tmp_path):
    from reports.io import atomic_path
    from testbed.sweep import remove_stale_temporaries

    (tmp_path / "keep.png").write_bytes(b"x")
    with pytest.raises(KeyboardInterrupt), atomic_path(tmp_path / "figure.png", ".png") as tmp:
        leftover = tmp
        raise KeyboardInterrupt
    open(tmp_path / ".figure.png.abcd1234.png", "wb").close()  # what a kill -9 leaves (atomic_path could not clean up)
    assert not os.path.exists(leftover)
    assert remove_stale_temporaries([tmp_path]) == 1 and sorted(os.listdir(tmp_path)) == ["keep.png"]
