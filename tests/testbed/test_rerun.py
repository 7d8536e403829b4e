"""Self-describing results: what result.json records of how it was made, and testbed.rerun driving a run again from it."""

import json
import subprocess
import sys

import pytest

from core.cli import UsageError
from core.provenance import REPO, file_digest, learned_files, provenance
from testbed.rerun import changed_files, first_difference, key_name, value_at
from testbed.runspec import RunSpec


def test_first_difference_names_the_first_key_path_that_differs():
    old = {"a": 1, "b": {"c": [1, {"d": 2.5}], "e": "x"}, "f": True, "learned_files": {"detectors/ad2.safetensors": "0"}}
    assert first_difference(old, json.loads(json.dumps(old))) is None
    assert first_difference(old, {**old, "a": 2}) == ("a",)
    assert first_difference(old, {**old, "b": {"c": [1, {"d": 2.6}], "e": "x"}}) == ("b", "c", 1, "d")
    assert key_name(("b", "c", 1, "d")) == "b.c[1].d" and value_at(old, ("b", "c", 1, "d")) == 2.5 and value_at(old, ("b", "c", 7)) is None
    assert first_difference(old, {**old, "b": {"c": [1], "e": "x"}}) == ("b", "c", 1)
    assert first_difference(old, {**old, "f": 1}) == ("f",)  # true is not 1 in a record
    assert first_difference(old, {k: v for k, v in old.items() if k != "f"}) == ("f",)
    path = first_difference(old, {**old, "learned_files": {"detectors/ad2.safetensors": "1"}})  # a key with dots in it
    assert key_name(path) == "learned_files.detectors/ad2.safetensors" and value_at(old, path) == "0"
    assert first_difference(old, {**old, "b": {**old["b"], "new": 3}, "g": 4}) is None  # what a newer version adds is not compared


def test_a_spec_survives_its_record_and_a_foreign_one_is_refused():
    spec = RunSpec(agent="fuser", seed=2, attack="snal", epsilon=4, interval=4, attack_start=1500, width=200, agent_timeout=1.5)
    record = json.loads(json.dumps(spec.record("town1/smoke")))
    assert RunSpec.from_record(record) == RunSpec(**{**spec.record("town1/smoke")})
    assert RunSpec.from_record({**record, "agent_timeout": 2}).agent_timeout == 2.0  # JSON may write a float as an int
    with pytest.raises(UsageError, match="does not know"):
        RunSpec.from_record({**record, "weather": "rain"})
    with pytest.raises(UsageError, match="seed"):
        RunSpec.from_record({**record, "seed": "0"})
    with pytest.raises(UsageError, match="blank_cameras"):
        RunSpec.from_record({**record, "blank_cameras": 1})


def test_learned_files_are_named_from_the_repository_and_checked_against_it(tmp_path):
    from agents.fuser.agent import WEIGHTS
    from attacks.snal import SNAL

    shipped = file_digest(WEIGHTS)
    files = learned_files(SNAL(), type("Plugin", (), {"learned_files": {str(WEIGHTS): shipped}})(), object())
    assert files == {"agents/fuser/weights.safetensors": shipped, "attacks/ghost_bank.npz": file_digest(REPO / "attacks/ghost_bank.npz")}
    assert changed_files(files) == []
    stray = tmp_path / "w.safetensors"
    stray.write_bytes(b"x")
    lines = changed_files({"agents/fuser/weights.safetensors": "0" * 64, str(stray): file_digest(stray), "gone/w.safetensors": "1" * 64})
    assert len(lines) == 2 and "differs" in lines[0] and "not here" in lines[1]


def test_provenance_names_the_commit_the_lock_and_the_cpu():
    p = provenance()
    assert p["requirements_sha256"] == file_digest(REPO / "requirements.txt")
    if (REPO / ".git").exists():
        assert len(p["commit"]) == 40 and isinstance(p["dirty"], bool)
    assert p["python"].count(".") == 2 and p["packages"]["numpy"]
    assert set(p["cpu"]) == {"model", "simd_flags", "pins"}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A gated expert run with an attack and a user detector on town1/smoke, made by the route CLI: its folder."""
    first = tmp_path_factory.mktemp("rerun") / "first"
    args = "--agent expert --route town1/smoke --traffic none --attack esia --interval 3 --attack-start 40".split()
    args += ["--detector", "tests/detectors/stub.py:LateAlarm", "--fallback", "hold", "--width", "64", "--height", "48"]
    proc = subprocess.run([sys.executable, "-m", "testbed.route", "--no-progress", *args, "--out", str(first)], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return first


@pytest.mark.slow
def test_the_record_holds_the_spec_the_gate_and_the_learned_files(recorded):
    record = json.loads((recorded / "result.json").read_text())
    assert record["spec"]["fallback"] == "hold" and record["spec"]["width"] == 64 and record["spec"]["attack_start"] == 40
    assert record["spec"]["detector"] == "tests/detectors/stub.py:LateAlarm" and record["gate"]["threshold"] > 0
    assert record["learned_files"] == {} and record["alarms"]  # the stub loads nothing and alarms on frames 100-139
    assert record["attacked_frames"] == len(range(40, record["frames"], 3))  # the last observation is never answered


@pytest.mark.slow
def test_rerun_reproduces_the_run(cli, recorded, tmp_path):
    """The record names a user's detector (a file), so the rerun needs --trust-plugins; with it, the same run."""
    proc = cli("testbed.rerun", "--no-progress", "--trust-plugins", str(recorded / "result.json"), "--out", str(tmp_path / "again"))
    assert proc.returncode == 0 and "identical" in proc.stdout, proc.stdout + proc.stderr


@pytest.mark.slow
def test_a_record_listing_alarms_frame_by_frame_reruns_identical(cli, recorded, tmp_path):
    """Records made before alarms were written as spans list one entry an alarmed frame: the rerun compacts them the
    same way, so they still compare."""
    record = json.loads((recorded / "result.json").read_text())
    frames = [{"frame": f, "label": a["label"], "score": a["score"]} for a in record["alarms"] for f in range(a["first"], a["last"] + 1)]
    assert len(frames) > len(record["alarms"])  # the stub's alarms run over many frames
    (tmp_path / "old.json").write_text(json.dumps({**record, "alarms": frames}))
    proc = cli("testbed.rerun", "--no-progress", "--trust-plugins", str(tmp_path / "old.json"), "--out", str(tmp_path / "again"))
    assert proc.returncode == 0 and "identical" in proc.stdout, proc.stdout + proc.stderr


@pytest.mark.slow
def test_a_record_naming_a_user_detector_is_refused_without_trust(recorded, tmp_path, capsys):
    """The same record without --trust-plugins: one line naming the file it would import, exit 2, before any folder."""
    import testbed.rerun

    assert testbed.rerun.main([str(recorded / "result.json"), "--no-progress", "--out", str(tmp_path / "no")]) == 2
    err = [l for l in capsys.readouterr().err.splitlines() if l.strip()]
    assert len(err) == 1 and "tests/detectors/stub.py" in err[0] and "--trust-plugins" in err[0] and not (tmp_path / "no").exists()


@pytest.mark.slow
def test_rerun_names_the_first_difference(recorded, tmp_path, monkeypatch, capsys):
    """A run that comes out otherwise (here: cut after 5 frames) exits 1 naming the first key that differs."""
    import testbed.rerun
    from sim.runner import run_route

    monkeypatch.setattr(testbed.rerun, "run_route", lambda *a, **k: run_route(*a, **k, max_frames=5))
    assert testbed.rerun.main([str(recorded / "result.json"), "--no-progress", "--trust-plugins", "--out", str(tmp_path / "cut")]) == 1
    assert "first at attack.mean_abs_perturbation (recorded 14.8" in capsys.readouterr().out  # no frame of the cut run was attacked


@pytest.mark.slow
def test_rerun_bad_input_one_line_exit_2(recorded, tmp_path, capsys):
    import testbed.rerun

    record = json.loads((recorded / "result.json").read_text())
    nospec = tmp_path / "nospec.json"
    nospec.write_text(json.dumps({k: v for k, v in record.items() if k != "spec"}))
    foreign = tmp_path / "foreign.json"
    foreign.write_text(json.dumps({**record, "spec": {**record["spec"], "agent": "nobody"}}))
    cases = ((tmp_path / "missing.json", "cannot read"), (recorded / "trace.npz", "not valid JSON"), (nospec, "no run spec"), (foreign, "unknown agent"))
    for bad, mentions in cases:
        assert testbed.rerun.main([str(bad), "--out", str(tmp_path / "bad")]) == 2
        lines = [l for l in capsys.readouterr().err.splitlines() if l.strip()]
        assert len(lines) == 1 and mentions in lines[0], lines
    assert not (tmp_path / "bad").exists()
