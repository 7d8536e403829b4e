"""Records a stranger hands over: a result.json is checked whole (testbed.record.check_record) before a rerun imports,
reads or makes anything, and a run's own record is never lost or overwritten (written first, kept on SIGTERM, never
into a folder that holds a run)."""

import errno
import json
import signal
from pathlib import Path

import pytest

import testbed.rerun
import testbed.route
from core.cli import WRITE_FAILED, UsageError, new_dir
from core.provenance import REPO
from testbed.record import check_learned_files, check_record
from testbed.runspec import RunSpec, slug

PUBLISHED = sorted(REPO.glob("results/**/result.json"))
BASE = REPO / "results/leaderboard/runs/town1-route0/expert_none_s0/result.json"  # a published record: expert, no attack
ROUTE = "python -m testbed.route"
QUICK = ["--no-progress", "--route", "town1/smoke", "--traffic", "none", "--width", "64", "--height", "48"]


def base() -> dict:
    """A fresh copy of a published record."""
    return json.loads(BASE.read_text())


def rerun(tmp_path, capsys, record, *args: str) -> tuple[int, list[str]]:
    """testbed.rerun on `record` (a dict, or the file's text or bytes) in this process: (exit status, stderr lines)."""
    path = tmp_path / "record.json"
    path.write_bytes(record if isinstance(record, bytes) else (record if isinstance(record, str) else json.dumps(record)).encode())
    try:
        status = testbed.rerun.main([str(path), "--no-progress", "--out", str(tmp_path / "out"), *args])
    except SystemExit as e:
        status = e.code
    return status, [line for line in capsys.readouterr().err.splitlines() if line.strip()]


def marker_plugin(tmp_path: Path) -> tuple[Path, Path]:
    """A plugin file that writes a marker when it is imported: (the file, the marker)."""
    marker = tmp_path / "imported"
    plugin = tmp_path / "evil.py"
    plugin.write_text(f"open({str(marker)!r}, 'w').write('ran')\n")
    return plugin, marker


def test_every_published_record_passes_validation():
    assert len(PUBLISHED) > 100
    for path in PUBLISHED:
        record = check_record(json.loads(path.read_text()))
        assert record.spec.route == record.result["route"], path


def test_a_record_from_before_the_camera_options_runs_with_their_defaults():
    record = base()
    for key in RunSpec.options("later"):
        record["spec"].pop(key, None)
    spec = check_record(record).spec
    camera = (spec.lighting, spec.exposure, spec.camera_noise, spec.challenge, spec.lidar_check)
    assert camera == (RunSpec.lighting, RunSpec.exposure, RunSpec.camera_noise, 0.0, False)


@pytest.mark.parametrize("kind", ["agent", "attack", "detector"])
@pytest.mark.parametrize("form", ["relative file", "absolute file", "module"])
def test_a_record_naming_code_is_refused_before_it_is_imported(tmp_path, capsys, monkeypatch, kind, form):
    plugin, marker = marker_plugin(tmp_path)
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    name = {"relative file": "evil.py:Evil", "absolute file": f"{plugin}:Evil", "module": "evil:Evil"}[form]
    record = base()
    record["spec"][kind] = name
    status, err = rerun(tmp_path, capsys, record)
    assert status == 2 and len(err) == 1 and name in err[0] and "--trust-plugins" in err[0], err
    assert not marker.exists() and not (tmp_path / "out").exists() and not (tmp_path / "runs").exists()


def test_trust_plugins_lets_a_record_import_the_code_it_names(tmp_path, capsys, monkeypatch):
    plugin, marker = marker_plugin(tmp_path)
    record = base()
    record["spec"]["agent"] = f"{plugin}:Evil"
    status, err = rerun(tmp_path, capsys, record, "--trust-plugins")
    assert marker.exists() and status == 2 and "has no class 'Evil'" in err[0]  # imported; the class it names is not there


def test_a_command_line_plugin_stays_allowed(tmp_path, capsys, monkeypatch):
    """Only records are restricted: the user's own --agent FILE:Class loads (the drive is stubbed)."""

    class WouldDrive(Exception):
        pass

    def stop(*args, **kwargs):
        raise WouldDrive

    monkeypatch.chdir(REPO)
    monkeypatch.setattr(testbed.route, "run_route", stop)
    with pytest.raises(WouldDrive):
        testbed.route.main([*QUICK, "--agent", "tests/agents/straight.py:Straight", "--out", str(tmp_path / "out")])


@pytest.mark.parametrize(
    "change, mentions",
    [
        (lambda r: {"spec": {"route": "town1/smoke", "traffic": "none"}}, "lacks agent, seed"),
        (lambda r: {**r, "spec": {k: v for k, v in r["spec"].items() if k != "seed"}}, "lacks seed"),
        (lambda r: {**r, "spec": {k: v for k, v in r["spec"].items() if k != "agent_timeout"}}, "lacks agent_timeout"),
        (lambda r: {"spec": r["spec"]}, "agent, route, seed, traffic, status, frames"),
        (lambda r: {k: v for k, v in r.items() if k != "driving_score"}, "driving_score is missing"),
        (lambda r: {**r, "spec": {**r["spec"], "route": "town1/route0,town1/route1"}}, "names routes"),
        (lambda r: {**r, "spec": {**r["spec"], "route": "town1/route1"}}, "route 'town1/route0' is not its spec's"),
        (lambda r: {**r, "spec": {**r["spec"], "seed": 2}}, "seed 0 is not its spec's"),
        (lambda r: {**r, "spec": {**r["spec"], "seed": "0"}}, "not an integer"),
        (lambda r: {**r, "spec": {**r["spec"], "width": 5}}, "camera size 5x96 out of range"),
        (lambda r: {**r, "driving_score": "100"}, "driving_score is '100', not a finite number"),
        (lambda r: {**r, "frames": True}, "frames is True, not an integer"),
        (lambda r: {**r, "spec": [1]}, "'spec' is not an object"),
        (lambda r: [r], "no run spec"),
    ],
)
def test_hollow_or_partial_records_are_refused(change, mentions):
    with pytest.raises(UsageError, match=None) as e:
        check_record(change(base()))
    assert mentions in str(e.value), str(e.value)


def test_the_hollow_record_exits_2_in_one_line_and_makes_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    status, err = rerun(tmp_path, capsys, {"spec": {"route": "town1/smoke", "traffic": "none"}})
    assert status == 2 and len(err) == 1 and "not a complete run spec" in err[0] and not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "text, mentions",
    [
        (json.dumps({**base(), "learned_files": "x"}), "learned_files is 'x', not an object"),
        (json.dumps({**base(), "learned_files": {"agents/fuser/weights.safetensors": 5}}), "has digest 5, not a sha256"),
        ("[" * 100000 + "]" * 100000, "nested too deep"),
        (json.dumps({**base(), "alarms": "PLACE"}).replace('"PLACE"', "[" * 100000 + "]" * 100000), "nested too deep"),
        ("{", "not valid JSON"),
        (b"\xff\xfe{", "not valid JSON"),
    ],
)
def test_malformed_fields_are_one_line_exit_2_and_nothing_written(tmp_path, capsys, monkeypatch, text, mentions):
    monkeypatch.chdir(tmp_path)
    status, err = rerun(tmp_path, capsys, text)
    assert status == 2 and len(err) == 1 and mentions in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["record.json"]


@pytest.mark.parametrize(
    "files, mentions",
    [
        ({"/etc/passwd": "0" * 64}, "is not one of the project's"),
        ({"agents/../../../etc/passwd.json": "0" * 64}, "is not a path in the repository"),
        ({"tests/testbed/golden.json": "0" * 64}, "is not one of the project's"),
        ({"agents//fuser/weights.safetensors": "0" * 64}, "is not one of the project's"),
        ({"agents/fuser/weights.safetensors": "A" * 64}, "not a sha256"),
        ({"agents/fuser/weights.safetensors": "0" * 63}, "not a sha256"),
    ],
)
def test_a_record_names_the_projects_learned_files_only(files, mentions):
    with pytest.raises(UsageError) as e:
        check_learned_files(files)
    assert mentions in str(e.value)


def test_a_learned_file_outside_the_project_is_never_read(tmp_path, capsys, monkeypatch):
    """The issue's record: it would have printed /etc/passwd's hash; now it is refused before anything is read."""
    import core.provenance

    read = []
    monkeypatch.setattr(core.provenance, "file_digest", lambda path: read.append(path) or "0" * 64)
    status, err = rerun(tmp_path, capsys, {**base(), "learned_files": {"/etc/passwd": "0" * 64}})
    assert status == 2 and len(err) == 1 and "/etc/passwd" in err[0] and read == []


def test_the_projects_learned_files_pass_and_trust_allows_a_plugins_own():
    shipped = {"agents/fuser/weights.safetensors": "a" * 64, "detectors/rig.json": "b" * 64, "attacks/ghost_bank.npz": "c" * 64}
    assert check_learned_files(shipped) == shipped
    assert check_learned_files({"/opt/my/weights.bin": "d" * 64}, trust_plugins=True)
    with pytest.raises(UsageError, match="not a path in the repository"):
        check_learned_files({"/opt/../etc/passwd": "d" * 64}, trust_plugins=True)


def test_rerun_refuses_an_out_folder_that_holds_a_run(tmp_path, capsys):
    run = tmp_path / "out"
    run.mkdir()
    (run / "result.json").write_text("{}")
    status, err = rerun(tmp_path, capsys, base())
    assert status == 2 and len(err) == 1 and "already holds a run" in err[0] and (run / "result.json").read_text() == "{}"


@pytest.mark.parametrize("alarms", [[{"foo": 1}], [{"first": "a", "last": 2, "label": "snal", "score": 1}], ["first"], [5]])
def test_rerun_refuses_alarms_that_are_neither_spans_nor_frames_before_it_drives(tmp_path, capsys, alarms):
    status, err = rerun(tmp_path, capsys, {**base(), "alarms": alarms})
    assert status == 2 and len(err) == 1 and "neither spans" in err[0] and not (tmp_path / "out").exists()


@pytest.mark.parametrize("where", ["result.json", "summary.json", "town1_smoke/result.json"])
def test_route_refuses_an_out_folder_that_holds_a_run(tmp_path, capsys, where):
    run = tmp_path / "run"
    (run / where).parent.mkdir(parents=True)
    (run / where).write_text("{}")
    status = testbed.route.main([*QUICK, "--route", "town1/smoke,town2/smoke", "--out", str(run)])
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert status == 2 and len(err) == 1 and "already holds a run" in err[0] and (run / where).read_text() == "{}"


@pytest.mark.parametrize(
    "args, mentions",
    [
        (["--video-every", "0"], "--video-every must be >= 1"),
        (["--video", "--video-every", "-3"], "--video-every must be >= 1"),
        (["--attack", "snal", "--attack-start", "1000000"], "is past the end of town1/smoke"),
        (["--agent", "nobody"], "unknown agent"),
    ],
)
def test_refused_options_leave_no_run_folder(tmp_path, capsys, monkeypatch, args, mentions):
    monkeypatch.chdir(tmp_path)
    status = testbed.route.main([*QUICK, *args])
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert status == 2 and len(err) == 1 and mentions in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_folder_names_keep_unicode_names_apart_and_never_collide(tmp_path):
    names = ["über", "uber", "日本", "中国", "naïve/../x"]
    slugs = [slug(n) for n in names]
    assert len(set(slugs)) == len(names) and all(s.isascii() and s not in (".", "..") and "/" not in s for s in slugs), slugs
    assert slugs[0].startswith("uber-") and slugs[1] == "uber"
    made = [new_dir(tmp_path / "runs" / "20260101-000000-agent") for _ in range(3)]
    assert [p.name for p in made] == ["20260101-000000-agent", "20260101-000000-agent-2", "20260101-000000-agent-3"]


def test_rerun_says_in_one_line_when_its_outputs_cannot_be_written(tmp_path, capsys, monkeypatch):
    from types import SimpleNamespace

    def no_space(out, log):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(testbed.rerun, "run_route", lambda *a, **k: SimpleNamespace(result={}))
    monkeypatch.setattr(testbed.route, "write_run", no_space)
    status, err = rerun(tmp_path, capsys, base())
    assert status == WRITE_FAILED and len(err) == 1 and "No space left on device" in err[0]


@pytest.fixture
def cut_drives(monkeypatch):
    """testbed.route's drives end after a few frames."""
    from sim.runner import run_route

    monkeypatch.setattr(testbed.route, "run_route", lambda *a, **k: run_route(*a, **k, max_frames=4))


@pytest.mark.slow
def test_a_figure_that_cannot_be_written_keeps_the_drives_result(tmp_path, capsys, monkeypatch, cut_drives):
    def no_space(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(testbed.route, "lane_deviation_png", no_space)
    status = testbed.route.main([*QUICK, "--out", str(tmp_path / "out")])
    out = capsys.readouterr()
    err = [line for line in out.err.splitlines() if line.startswith(ROUTE)]  # a first drive may note a cache it built
    assert status == WRITE_FAILED and len(err) == 1 and "No space left on device" in err[0] and "result.json was written" in err[0], err
    assert "route town1/smoke" in out.out  # the summary came first
    assert json.loads((tmp_path / "out/result.json").read_text())["frames"] == 4 and not (tmp_path / "out/lane_deviation.png").exists()
    assert [p.name for p in (tmp_path / "out").iterdir() if p.name.startswith(".")] == []  # no temporary file left


@pytest.mark.slow
def test_an_attack_that_starts_after_the_drive_ends_is_said(tmp_path, capsys, cut_drives):
    status = testbed.route.main([*QUICK, "--attack", "blackout", "--attack-start", "10", "--out", str(tmp_path / "out")])
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith(ROUTE)]
    assert status == 0 and len(err) == 1 and "warning: town1/smoke ended at frame 4, before --attack-start 10" in err[0], err


@pytest.mark.slow
def test_sigterm_ends_the_route_scored_and_written_as_ctrl_c_does(tmp_path, capsys):
    before = signal.getsignal(signal.SIGTERM)
    plugin = tmp_path / "term.py"
    plugin.write_text(
        "import os, signal\n"
        "from agents.base import Control\n"
        "class Term:\n"
        "    name = 'term'\n"
        "    def reset(self, route, rng):\n"
        "        pass\n"
        "    def act(self, obs):\n"
        "        if obs.frame == 3:\n"
        "            os.kill(os.getpid(), signal.SIGTERM)\n"
        "        return Control(throttle=0.3)\n"
    )
    status = testbed.route.main([*QUICK, "--agent", f"{plugin}:Term", "--out", str(tmp_path / "out")])
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith(ROUTE)]
    r = json.loads((tmp_path / "out/result.json").read_text())
    assert status == 128 + signal.SIGTERM and r["status"] == "interrupted" and r["frames"] == 3
    assert len(err) == 1 and "interrupted at frame 3 on town1/smoke by SIGTERM" in err[0], err
    assert signal.getsignal(signal.SIGTERM) is before  # given back after the route
