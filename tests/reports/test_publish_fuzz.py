"""Generated sweep folders against `python -m reports.publish` over a published study: result.json files with keys
missing, values of the wrong kind, JSON cut short or bytes that are no text, junk files and folders, runs nested in
runs. Each publish ends with exit status 0 or 2 and never a traceback, writes nothing outside the study's folder
(and its temporary folders beside it, gone at the end), and leaves the published study byte for byte as it was
unless it succeeded; a study it publishes is one the results page reads."""

import contextlib
import hashlib
import io
import json
import os
import shutil
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.provenance import REPO
from reports import publish
from reports.findings import load_study

EXAMPLES = 220
REAL = REPO / "results/gated/runs/fuser-ad2-hold_snal_eps8_d1_from1500_s0/result.json"
NEEDED = {  # what publish reads of a gated, attacked run (None: the value whole; a dict: the keys read within)
    **dict.fromkeys(("agent", "route", "seed", "status", "driving_score", "route_completion", "infraction_penalty", "route_length_m")),
    "attack": {"name": None, "interval": None},
    "lane_deviation": {"mean_abs": None, "std_abs": None},
    **dict.fromkeys(("infractions", "outside_route_lanes_pct", "route_deviation", "vehicle_blocked", "route_timeout", "fallback")),
    "detection_delay": {"missed": None, "bursts": None},
    **dict.fromkeys(("false_alarms_per_km", "fallback_frames", "ticks_per_second")),
}


def pick(record: dict, needed: dict) -> dict:
    """The keys `needed` names of `record`, nested."""
    return {k: record[k] if sub is None else pick(record[k], sub) for k, sub in needed.items()}


def smallest_runs() -> dict[str, dict]:
    """Three runs from one real result.json, cut to what publish reads: gated and plain under SNAL on one route
    (a with/without table), and a plain run without attack on another (a leaderboard)."""
    gated = pick(json.loads(REAL.read_text()), NEEDED)
    plain = {k: v for k, v in gated.items() if k not in ("fallback", "detection_delay", "false_alarms_per_km", "fallback_frames", "ticks_per_second")}
    clean = {**plain, "route": "town1/route1", "attack": {"name": "none", "interval": None}}
    return {"gated": gated, "plain": plain, "clean": clean}


RUNS = smallest_runs()
LOG = json.dumps({"command": "python -m testbed.sweep --preset gated_hold", "started": "2026-12-21T12:26:42Z", "wall_seconds": 60.0}) + "\n"


def key_paths(value, prefix=()) -> list[tuple]:
    """Every key path in a record, the objects' own included."""
    if not isinstance(value, dict):
        return []
    return [p for k, v in value.items() for p in [(*prefix, k), *key_paths(v, (*prefix, k))]]


PATHS = sorted({p for r in RUNS.values() for p in key_paths(r)})
json_values = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(10**20), 10**20),
        st.sampled_from([10**400, 0, -1, 1]),
        st.floats(allow_nan=True, allow_infinity=True),
        st.text(max_size=8),
        st.sampled_from(["", "none", "hold", "../x", "a/b", "town1", "snal", "`<b>`"]),
    ),
    lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=4), inner, max_size=3)),
    max_leaves=6,
)
plausible = st.one_of(  # values a record could hold: the tables must take any of them where the kind fits
    st.floats(allow_nan=False, allow_infinity=False),
    st.integers(-5, 10**6),
    st.booleans(),
    st.sampled_from(["none", "snal", "esia", "poltergeist", "hold", "brake", "safety", "town1/route0", "seed1000/route0", "completed", "a_b", "`<b>`"]),
)
run_names = st.sampled_from(sorted(RUNS))
mutation = st.one_of(
    st.tuples(st.just("drop"), run_names, st.sampled_from(PATHS)),
    st.tuples(st.just("set"), run_names, st.sampled_from(PATHS), plausible),
    st.tuples(st.just("set"), run_names, st.sampled_from(PATHS), json_values),
    st.tuples(st.just("truncate"), run_names, st.floats(0.0, 0.999)),
    st.tuples(st.just("bytes"), run_names, st.binary(max_size=16)),
    st.tuples(st.just("top"), run_names, json_values),
    st.tuples(
        st.just("junk"),
        st.sampled_from(["", "gated", "deep/er", "clean/x"]),
        st.sampled_from(["notes.txt", "trace.npz", "table2_poltergeist.md", "manifest.json", "sweep_log.jsonl", ".result.json.1.tmp", "result.json"]),
        st.binary(max_size=24),
    ),
    st.tuples(st.just("nest"), run_names, run_names),
    st.tuples(st.just("folder"), st.sampled_from(["result.json", "gated/result.json", "runs/runs"])),
    st.tuples(st.just("log"), st.sampled_from(["{bad\n", "[]\n", '{"wall_seconds": "1"}\n', '{"command": 3}\n', "\n\n", '{"command": "x"}\n'])),
)


def mutate(src: Path, records: dict, m: tuple) -> None:
    """Apply one mutation to the sweep folder (records: its runs' dicts, changed in place until written)."""
    kind = m[0]
    if kind in ("drop", "set"):
        *parents, last = m[2]
        target = records[m[1]]
        for k in parents:
            target = target.get(k) if isinstance(target, dict) else None
        if isinstance(target, dict) and (kind == "set" or last in target):
            if kind == "drop":
                del target[last]
            else:
                target[last] = m[3]
        write_run(src, m[1], records[m[1]])
    elif kind == "truncate":
        text = (src / m[1] / "result.json").read_bytes()
        (src / m[1] / "result.json").write_bytes(text[: int(len(text) * m[2])])
    elif kind == "bytes":
        (src / m[1] / "result.json").write_bytes(m[2])
    elif kind == "top":
        (src / m[1] / "result.json").write_text(json.dumps(m[2]))
    elif kind == "junk":
        (src / m[1]).mkdir(parents=True, exist_ok=True)
        if not (src / m[1] / m[2]).is_dir():
            (src / m[1] / m[2]).write_bytes(m[3])
    elif kind == "nest":
        if (src / m[1] / "result.json").is_file() and (src / m[2]).is_dir():  # a run inside another run's folder
            (src / m[2] / "runs" / m[1]).mkdir(parents=True, exist_ok=True)
            shutil.copy(src / m[1] / "result.json", src / m[2] / "runs" / m[1] / "result.json")
    elif kind == "folder":
        if not (src / m[1]).exists():
            (src / m[1]).mkdir(parents=True)
    elif kind == "log":
        (src / publish.SWEEP_LOG).write_text(LOG + m[1])


def write_run(src: Path, name: str, record: dict) -> None:
    """A run's result.json as testbed.route writes it (NaN where a value is NaN)."""
    (src / name).mkdir(parents=True, exist_ok=True)
    (src / name / "result.json").write_text(json.dumps(record, indent=2))


def sweep_folder(src: Path) -> dict:
    """The three smallest runs and a log, as a sweep leaves them; returns the runs' dicts."""
    records = json.loads(json.dumps(RUNS))
    for name, r in records.items():
        write_run(src, name, r)
        (src / name / "trace.npz").write_bytes(b"not published")
    (src / publish.SWEEP_LOG).write_text(LOG)
    return records


def tree_digest(root: Path, leave_out: Path | None = None) -> str:
    """sha256 over a folder's paths, kinds and bytes (`leave_out`: a folder inside not counted)."""
    h = hashlib.sha256()
    for folder, dirs, files in os.walk(root):
        dirs.sort()
        if leave_out is not None and Path(folder) == leave_out.parent and leave_out.name in dirs:
            dirs.remove(leave_out.name)
        for name in sorted(dirs + files):
            path = Path(folder) / name
            h.update(os.fsencode(path.relative_to(root)) + b"\0")
            if path.is_symlink():
                h.update(b"link:" + os.fsencode(os.readlink(path)))
            elif path.is_file():
                h.update(b"file:" + hashlib.sha256(path.read_bytes()).digest())
            else:
                h.update(b"dir")
    return h.hexdigest()


def run_publish(*args: str) -> tuple[int, str]:
    """(exit status, stderr) of `python -m reports.publish ARGS`, run in this process."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = publish.main(list(args))
        except SystemExit as e:  # argparse's own exits
            rc = e.code
    return rc, err.getvalue()


def test_the_smallest_runs_publish_into_a_study_the_page_reads(tmp_path):
    sweep_folder(tmp_path / "src")
    assert run_publish(str(tmp_path / "src"), str(tmp_path / "out" / "gated"), "--planned", "3") == (0, "")
    study = load_study(tmp_path / "out" / "gated")
    assert len(study.results) == 3 and (tmp_path / "out" / "gated" / "gate_hold.md").is_file() and (tmp_path / "out" / "gated" / "leaderboard.md").is_file()


def test_generated_sweep_folders_never_harm_the_published_study(tmp_path):
    template = tmp_path / "template"
    sweep_folder(tmp_path / "first")
    assert run_publish(str(tmp_path / "first"), str(template), "--planned", "3")[0] == 0

    @settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None)
    @given(st.lists(mutation, min_size=1, max_size=3))
    def check(mutations):
        with tempfile.TemporaryDirectory(dir=tmp_path) as root:
            root = Path(root)
            src, out = root / "sweep", root / "out"
            records = sweep_folder(src)
            for m in mutations:
                mutate(src, records, m)
            study = out / "gated"
            shutil.copytree(template, study)
            before, around = tree_digest(study), tree_digest(root, leave_out=out)
            rc, err = run_publish(str(src), str(study), "--planned", "3")
            assert rc in (0, 2), err
            assert "Traceback" not in err
            assert tree_digest(root, leave_out=out) == around, "wrote outside the study's folder"
            assert sorted(p.name for p in out.iterdir()) == ["gated"], "left a temporary folder beside the study"
            if rc == 2:
                assert err.count("\n") == 1 and err.startswith(f"{publish.PROG}: error: "), err
                assert tree_digest(study) == before, "a refused publish changed the study"
            else:
                assert err == "" and load_study(study).results

    check()
