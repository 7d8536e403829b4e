"""Generated records against testbed.rerun (the drive stubbed out): published records with keys dropped, values of the
wrong type, odd strings, plugins that are code, odd learned files, nested junk, and files that are not records at all.
Each ends with exit status 2 and one line on stderr, or passes validation and reaches the drive (stopped there). Never a
traceback, never a file written outside the named --out folder, never the code a record names run."""

import copy
import json
import shutil

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import testbed.rerun
from core.provenance import REPO

BASES = [
    json.loads((REPO / path).read_text())
    for path in (
        "results/leaderboard/runs/town1-route0/expert_none_s0/result.json",  # expert, no attack, no learned files
        "results/gated/runs/fuser_poltergeist_d2_from1500_s0/result.json",  # fuser under attack, gated by AD²: learned files
    )
]
EXAMPLES = 300  # mutated records; with the junk files, 360 in all
JUNK_FILES = 60
DEEP = "[" * 5000 + "]" * 5000


class WouldDrive(Exception):
    """Validation passed: the rerun would drive here."""


def stop(*args, **kwargs):
    raise WouldDrive


odd_text = st.sampled_from(
    [
        "",
        " ",
        "none",
        "expert",
        "fuser",
        "lidar",
        "snal",
        "esia",
        "blackout",
        "ad2",
        "ad2_hard",
        "brake",
        "hold",
        "dense",
        "noon",
        "dusk",
        "high",
        "town1/route0",
        "town1/route0,town1/route0",
        "town1/route0,town1/route1",
        "town1/route99",
        "atlantis/route0",
        "/",
        ":",
        "..",
        "../../etc/passwd",
        "/etc/passwd",
        "C:\\Windows",
        "nul\x00byte",
        "日本語",
        "über",
        "\u202etxt.exe",
        "x" * 300,
        "agents.expert:Expert",
        "os:system",
        "tests/agents/straight.py:Straight",
    ]
)
junk = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(10**20), 10**20),
        st.floats(allow_nan=True, allow_infinity=True),
        st.text(max_size=12),
        odd_text,
    ),
    lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=6,
)
digest = st.one_of(st.sampled_from(["0" * 64, "f" * 64, "F" * 64, "0" * 63, "", "g" * 64]), junk)
learned_name = st.one_of(
    odd_text,
    st.sampled_from(["agents/fuser/weights.safetensors", "detectors/rig.json", "agents/../../../etc/passwd.json", "/etc/passwd", "agents//x.npz"]),
    st.sampled_from(["attacks/./ghost_bank.npz", "agents/fuser/weights.safetensors/..", "agents\\fuser\\w.npz"]),
)


@st.composite
def mutated(draw, plugin_names):
    """A published record with one to four mutations: (the record's text, what was done)."""
    record = copy.deepcopy(draw(st.sampled_from(BASES)))
    done = []
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["drop", "drop_spec", "set", "set_spec", "odd_spec", "plugin", "learned", "learned_junk", "nested"]))
        spec = record.get("spec") if isinstance(record.get("spec"), dict) else {}
        if op == "drop" and record:
            record.pop(draw(st.sampled_from(sorted(record))))
        elif op == "drop_spec" and spec:
            spec.pop(draw(st.sampled_from(sorted(spec))))
        elif op == "set":
            record[draw(st.sampled_from(sorted(record) or ["spec"]))] = draw(junk)
        elif op == "set_spec" and spec:
            spec[draw(st.sampled_from(sorted(spec)))] = draw(junk)
        elif op == "odd_spec" and spec:
            spec[draw(st.sampled_from(sorted(spec)))] = draw(odd_text)
        elif op == "plugin" and spec:
            spec[draw(st.sampled_from(["agent", "attack", "detector"]))] = draw(st.sampled_from(plugin_names))
        elif op == "learned" and isinstance(record.get("learned_files"), dict):
            record["learned_files"][draw(learned_name)] = draw(digest)
        elif op == "learned_junk":
            record["learned_files"] = draw(junk)
        elif op == "nested":
            record[draw(st.sampled_from(sorted(record) or ["spec"]))] = "NESTED"
        done.append(op)
    text = json.dumps(record).replace('"NESTED"', DEEP)
    return text, done


junk_file = st.one_of(
    st.binary(max_size=40),
    st.text(max_size=40).map(str.encode),
    junk.map(lambda v: json.dumps(v).encode()),
    st.sampled_from([b"", b"{", b"null", b"[]", b'{"spec": null}', b'{"spec": {}}', DEEP.encode(), b"\xff\xfe{}", b'{"spec": ' + DEEP.encode() + b"}"]),
)


@pytest.fixture
def sandbox(tmp_path, monkeypatch):
    """A working folder, a plugin file (and module) that leaves a marker if it is ever imported, and a check of one
    rerun: `check(record_bytes, use_out)` -> "rejected" or "valid"."""
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    marker = tmp_path / "imported"
    plugin = tmp_path / "evil_record_plugin.py"
    plugin.write_text(f"open({str(marker)!r}, 'w').write('ran')\nclass Evil:\n    name = 'evil'\n")
    monkeypatch.chdir(cwd)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(testbed.rerun, "run_route", stop)
    record = tmp_path / "record.json"
    out = tmp_path / "out"
    names = [f"{plugin}:Evil", "../evil_record_plugin.py:Evil", "evil_record_plugin:Evil", f"{plugin}", "os:system"]

    def check(data: bytes, use_out: bool, capsys) -> str:
        record.write_bytes(data)
        argv = [str(record), "--no-progress", *(["--out", str(out)] if use_out else [])]
        try:
            status = testbed.rerun.main(argv)
        except SystemExit as e:
            status = e.code
        except WouldDrive:
            status = None
        err = capsys.readouterr().err
        assert not marker.exists(), data[:300]
        assert "Traceback" not in err, err
        made = sorted(p.name for p in tmp_path.iterdir())
        assert set(made) <= {"cwd", "imported", "evil_record_plugin.py", "record.json", "out", "__pycache__"}, made
        if status is None:  # it would drive: into --out, or a new folder under runs/
            assert list(cwd.iterdir()) == ([] if use_out else [cwd / "runs"])
            shutil.rmtree(out if use_out else cwd / "runs")
            return "valid"
        lines = [line for line in err.splitlines() if line.strip()]
        assert status == 2 and len(lines) == 1 and lines[0].startswith("python -m testbed.rerun: error: "), (status, err, data[:300])
        assert list(cwd.iterdir()) == [] and not out.exists(), data[:300]
        return "rejected"

    check.names = names
    return check


def test_mutated_records_never_run_code_write_elsewhere_or_give_a_traceback(sandbox, capsys):
    outcomes = {"rejected": 0, "valid": 0}

    @settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    @given(mutated(sandbox.names), st.booleans())
    def run(case, use_out):
        text, _ = case
        outcomes[sandbox(text.encode(), use_out, capsys)] += 1

    run()
    assert sum(outcomes.values()) >= EXAMPLES and outcomes["rejected"] > 0


def test_files_that_are_not_records_are_one_line(sandbox, capsys):
    seen = []

    @settings(max_examples=JUNK_FILES, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    @given(junk_file)
    def run(data):
        seen.append(sandbox(data, True, capsys))

    run()
    assert len(seen) >= JUNK_FILES and set(seen) == {"rejected"}


def test_an_unmutated_record_reaches_the_drive(sandbox, capsys):
    """The fuzzing's base records are valid: the refusals above are the mutations', not the bases'."""
    for base in BASES:
        assert sandbox(json.dumps(base).encode(), True, capsys) == "valid"
