"""A two-configuration mini sweep writes the paper's tables and figure, and resumes without redoing runs."""

import json
import os
import shutil
import subprocess
import sys
from csv import reader
from pathlib import Path
from types import SimpleNamespace

import pytest

from sim.runner import without_wall_clock

SMALL = ("--width", "64", "--height", "48", "--blank-cameras")  # the expert ignores its cameras: none drawn (the run folders' names say so)


MINI = ("--preset", "mini", "--agents", "expert", "--route", "town1/smoke", "--traffic", "none", *SMALL)
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def expert_mini(tmp_path_factory):
    """The expert's mini sweep (no attack, and ESIA on every 4th frame), run once for the module: (its folder, the
    finished process). Tests copy the folder and build on it, as a user resumes a sweep."""
    out = tmp_path_factory.mktemp("mini")
    proc = subprocess.run([sys.executable, "-m", "testbed.sweep", *MINI, "--out", str(out)], cwd=ROOT, capture_output=True, text=True)
    return out, proc


@pytest.fixture
def sweep_here(capsys):
    """`python -m testbed.sweep ARGS...` in this process (its pool forks it): an object with returncode, stdout, stderr."""
    from testbed import sweep

    def run(*args: str) -> SimpleNamespace:
        code = sweep.main(list(args))
        out = capsys.readouterr()
        return SimpleNamespace(returncode=code, stdout=out.out, stderr=out.err)

    return run


@pytest.mark.slow
def test_mini_sweep_tables_and_resume(sweep_here, tmp_path, expert_mini):
    def sweep(out):
        return sweep_here(*MINI, "--out", str(out))

    first, proc = expert_mini
    shutil.copytree(first, tmp_path, dirs_exist_ok=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "running 2" in proc.stdout
    table = (tmp_path / "table4_esia.md").read_text()
    assert "| Agent |" in table and table.count("\n") >= 4  # header, rule, the no-attack row and the ESIA row
    csv = (tmp_path / "table8_esia_criteria.csv").read_text().splitlines()
    assert csv[0].startswith("Agent,Config,Seed,Route Completion Test")
    assert (tmp_path / "figure4_lane_deviation.png").stat().st_size > 10_000
    r = json.loads((tmp_path / "expert_esia_high_d4_64x48_blank_s0" / "result.json").read_text())
    assert r["attack"]["name"] == "esia" and r["attacked_frames"] > 0
    # break one run: the rerun redoes only that one
    (tmp_path / "expert_none_64x48_blank_s0" / "result.json").unlink()
    proc = sweep(tmp_path)
    assert proc.returncode == 0 and "1 of 2 runs already finished" in proc.stdout and "running 1" in proc.stdout
    # gated: the two ungated runs are reused, the two gated ones run, and the with/without table and chart appear
    proc = sweep_here(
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
    g = json.loads((tmp_path / "expert-tests-detectors-stub.py-LateAlarm-brake_none_64x48_blank_s0" / "result.json").read_text())
    assert g["agent"] == "expert" and g["fallback"] == "brake" and g["fallback_frames"] > 40 and g["false_alarms_per_km"] > 0
    rows = (tmp_path / "gate_brake.csv").read_text().splitlines()
    assert rows[0].startswith("Agent,Config,DS,DS gated,P,P gated,R,R gated,Collisions,Collisions gated") and len(rows) == 3
    assert "esia high d=4" in rows[2] and (tmp_path / "gate_brake_ds.png").stat().st_size > 10_000
    esia = dict(zip(*reader(rows[::2])))  # the header and the ESIA row: what it sent beside what got past
    ge = json.loads((tmp_path / "expert-tests-detectors-stub.py-LateAlarm-brake_esia_high_d4_64x48_blank_s0" / "result.json").read_text())
    assert esia["Mean perturbation"] == f"{ge['attack']['mean_abs_perturbation']:.2f}" and esia["Evaded"] == f"{ge['attacked_frames_unflagged']:.3f}"
    assert float(esia["Ticks/s"]) > 0
    assert (tmp_path / "table4_esia.md").read_text().count("\n") == table.count("\n")  # the paper's tables keep the agent on its own


@pytest.mark.slow
def test_sweep_with_a_crashing_agent_writes_its_tables_and_redoes_only_that_run(sweep_here, tmp_path, expert_mini):
    """An agent that raises at frame 50 fails its runs, the sweep goes on and writes every table (the cell
    marked), lists the failed runs with their messages, and a rerun redoes those runs only. (The expert's two
    runs come finished from the module's mini sweep.)"""
    shutil.copytree(expert_mini[0], tmp_path, dirs_exist_ok=True)
    args = (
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
    proc = sweep_here(*args)
    assert proc.returncode == 1, proc.stderr[-2000:]
    failed = [tmp_path / "raises50_none_64x48_blank_s0", tmp_path / "raises50_esia_high_d4_64x48_blank_s0"]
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
    proc = sweep_here(*args)
    assert proc.returncode == 1 and "2 of 4 runs already finished" in proc.stdout and "running 2 (2 failed before)" in proc.stdout
    assert {f: f.stat().st_mtime_ns for f in kept} == kept


def results(folder) -> dict:
    """Each run's result.json, minus the wall-clock keys, by run folder name."""
    return {p.parent.name: without_wall_clock(json.loads(p.read_text())) for p in sorted(Path(folder).glob("*/result.json"))}


@pytest.mark.slow
def test_ray_backend_gives_the_local_backends_results(tmp_path, monkeypatch, expert_mini):
    """The same mini sweep on Ray (`--backend ray`): the same run folders, results and tables as the local backend's."""
    ray = pytest.importorskip("ray", reason="the optional extra: pip install '.[ray]'")
    from testbed import sweep

    monkeypatch.setenv("RAY_worker_niceness", "0")  # Ray's default, 15, starves the runs beside any other work
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    try:
        assert sweep.main([*MINI, "--backend", "ray", "--out", str(tmp_path / "ray")]) == 0
    finally:
        ray.shutdown()
    local = expert_mini[0]
    a, b = results(tmp_path / "ray"), results(local)
    assert len(a) == 2 and a == b
    for name in ("table4_esia.md", "table8_esia_criteria.csv"):
        assert (tmp_path / "ray" / name).read_text() == (local / name).read_text()


def test_address_needs_the_ray_backend(capsys):
    from testbed import sweep

    assert sweep.main([*MINI, "--address", "127.0.0.1:6379"]) == 2
    assert "--address is for --backend ray" in capsys.readouterr().err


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
    assert run_name(RunSpec(agent="expert", blank_cameras=True)) == "expert_none_blank_s0"  # not the folder of the run that draws them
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
    from core.io import atomic_path
    from testbed.sweep import remove_stale_temporaries

    (tmp_path / "keep.png").write_bytes(b"x")
    with pytest.raises(KeyboardInterrupt), atomic_path(tmp_path / "figure.png", ".png") as tmp:
        leftover = tmp
        raise KeyboardInterrupt
    open(tmp_path / ".figure.png.abcd1234.png", "wb").close()  # what a kill -9 leaves (atomic_path could not clean up)
    assert not os.path.exists(leftover)
    assert remove_stale_temporaries([tmp_path]) == 1 and sorted(os.listdir(tmp_path)) == ["keep.png"]


def test_the_gated_presets_attack_a_driving_car_and_hold_adds_periodic_attacks():
    from testbed.sweep import GATED_START, PRESETS

    gated, hold = PRESETS["gated"](), PRESETS["gated_hold"]()
    assert gated[0]["attack"] == "none" and hold[: len(gated)] == gated
    assert {c["attack"] for c in gated[1:]} == {"poltergeist", "snal", "esia", "adaptive"}
    assert all(c["attack_start"] == GATED_START and c["interval"] == 1 for c in gated[1:])
    periodic = hold[len(gated) :]
    assert sorted((c["attack"], c["interval"]) for c in periodic) == sorted((a, d) for a in ("poltergeist", "snal", "esia") for d in (2, 4))
    assert all(c["attack_start"] == GATED_START for c in periodic)


def test_the_gated_study_is_two_seeds_of_64_runs():
    """The published gate study's size: per seed, both agents ungated and gated (hold over gated_hold, brake and lidar over gated)."""
    from testbed.sweep import PRESET_DEFAULTS, PRESETS

    assert PRESET_DEFAULTS["gated"]["seeds"] == PRESET_DEFAULTS["gated_hold"]["seeds"] == "0,1"
    per_agent = 2 * len(PRESETS["gated_hold"]()) + 2 * len(PRESETS["gated"]())  # ungated + hold, then brake and lidar
    assert 2 * per_agent == 64
