"""A published study survives bad input: reports.publish reads and checks every file first and swaps the new study
in whole, reports.findings names the damaged file, and both CLIs answer bad arguments and unwritable folders with
one line and exit status 2."""

import hashlib
import json
import os
import tempfile
from pathlib import Path

import pytest
from test_findings import result, sweep_folder

from reports import findings, publish


def digest(root: Path) -> str:
    """sha256 over a folder's relative paths and bytes."""
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        h.update(str(p.relative_to(root)).encode() + (p.read_bytes() if p.is_file() else b"/"))
    return h.hexdigest()


def cli(main, capsys, *args: str) -> tuple[int, str, str]:
    """(exit status, stdout, stderr) of a CLI's main, argparse's own exits included."""
    try:
        rc = main(list(args))
    except SystemExit as e:
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


def one_error(err: str, prog: str) -> str:
    """The single error line a CLI printed (asserted to be one line with the program's name)."""
    assert err.count("\n") == 1 and err.startswith(f"{prog}: error: "), err
    return err


@pytest.fixture
def study(tmp_path):
    """(sweep folder, published study folder) of two runs."""
    src = sweep_folder(tmp_path, [result(seed=0), result(attack="poltergeist", ds=10.0, seed=0)])
    dest = tmp_path / "results" / "paper"
    publish.publish(src, dest, planned=2)
    return src, dest


def test_a_bad_run_in_the_sweep_leaves_the_published_study_untouched(study, capsys):
    src, dest = study
    before = digest(dest)
    broken = result(seed=1)
    del broken["attack"]
    (src / "late_run").mkdir()
    (src / "late_run" / "result.json").write_text(json.dumps(broken))
    rc, _, err = cli(publish.main, capsys, str(src), str(dest), "--planned", "3")
    assert rc == 2 and f"{src / 'late_run' / 'result.json'}: attack is missing" in one_error(err, publish.PROG)
    assert digest(dest) == before and sorted(p.name for p in dest.parent.iterdir()) == ["paper"]


def test_a_cut_short_result_json_in_the_sweep_is_named_not_skipped(study, capsys):
    src, dest = study
    path = next(src.glob("*/result.json"))
    path.write_text(path.read_text()[:40])
    rc, _, err = cli(publish.main, capsys, str(src), str(dest), "--planned", "2")
    assert rc == 2 and f"{path} is not valid JSON" in one_error(err, publish.PROG)


def test_a_failed_write_while_the_new_study_is_made_keeps_the_old_one(study, monkeypatch, capsys):
    src, dest = study
    before = digest(dest)

    def full_disk(*args):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(publish, "write_study_tables", full_disk)
    rc, _, err = cli(publish.main, capsys, str(src), str(dest), "--planned", "2")
    assert rc == 2 and "No space left on device" in one_error(err, publish.PROG)
    assert digest(dest) == before and sorted(p.name for p in dest.parent.iterdir()) == ["paper"]


def test_a_failed_swap_puts_the_old_study_back(study, monkeypatch):
    src, dest = study
    before = digest(dest)
    renames = []
    real = os.rename

    def second_fails(a, b):
        renames.append(b)
        if len(renames) == 2:  # the new study into place, after the old one went aside
            raise OSError(5, "Input/output error")
        real(a, b)

    monkeypatch.setattr(publish.os, "rename", second_fails)
    with pytest.raises(OSError):
        publish.publish(src, dest, planned=2)
    assert digest(dest) == before and sorted(p.name for p in dest.parent.iterdir()) == ["paper"]


def test_a_republished_study_keeps_files_it_does_not_make(study):
    src, dest = study
    (dest / "README.txt").write_text("notes")
    (dest / "figures").mkdir()
    (dest / "stale_table.md").write_text("old")
    publish.publish(src, dest, planned=2)
    assert (dest / "README.txt").read_text() == "notes" and (dest / "figures").is_dir() and not (dest / "stale_table.md").exists()


@pytest.mark.parametrize("where", ["inside the sweep", "around the sweep", "the sweep itself"])
def test_a_study_is_never_published_into_or_around_its_own_sweep(study, capsys, where):
    src, dest = study
    source, target = {"inside the sweep": (src, src / "study"), "around the sweep": (dest / "runs", dest), "the sweep itself": (dest, dest)}[where]
    before = digest(src.parent)
    for _ in range(2):
        rc, _, err = cli(publish.main, capsys, str(source), str(target), "--planned", "1")
        assert rc == 2 and one_error(err, publish.PROG)
    assert digest(src.parent) == before


def test_a_folder_that_is_no_study_is_not_published_over(tmp_path, capsys):
    src = sweep_folder(tmp_path, [result()])
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "index.md").write_text("mine")
    rc, _, err = cli(publish.main, capsys, str(src), str(tmp_path / "docs"), "--planned", "1")
    assert rc == 2 and "no manifest.json" in one_error(err, publish.PROG) and (tmp_path / "docs" / "index.md").read_text() == "mine"


def read_only(monkeypatch, folder: Path) -> None:
    """Make `folder` refuse new files, as a read-only folder does (even to root, who chmod does not stop)."""
    mkstemp = tempfile.mkstemp

    def refuse(*args, dir=None, **kwargs):
        if dir is not None and Path(dir).resolve() == folder.resolve():
            raise PermissionError(13, "Permission denied", str(dir))
        return mkstemp(*args, dir=dir, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", refuse)


def test_publish_into_a_read_only_folder_or_onto_a_file_is_one_line(study, tmp_path, monkeypatch, capsys):
    src, dest = study
    (tmp_path / "a_file").write_text("x")
    rc, _, err = cli(publish.main, capsys, str(src), str(tmp_path / "a_file"), "--planned", "2")
    assert rc == 2 and "is not a folder" in one_error(err, publish.PROG) and (tmp_path / "a_file").read_text() == "x"
    before = digest(dest)
    read_only(monkeypatch, dest.parent)
    rc, _, err = cli(publish.main, capsys, str(src), str(dest), "--planned", "2")
    assert rc == 2 and "not writable" in one_error(err, publish.PROG) and digest(dest) == before


def test_findings_into_a_read_only_folder_or_onto_a_file_is_one_line(study, tmp_path, monkeypatch, capsys):
    results = study[1].parent
    (tmp_path / "a_file").write_text("x")
    rc, _, err = cli(findings.main, capsys, "--results", str(results), "--out", str(tmp_path / "a_file"))
    assert rc == 2 and "not writable" in one_error(err, findings.PROG)
    (tmp_path / "docs").mkdir()
    read_only(monkeypatch, tmp_path / "docs")
    rc, _, err = cli(findings.main, capsys, "--results", str(results), "--out", str(tmp_path / "docs"))
    assert rc == 2 and "not writable" in one_error(err, findings.PROG) and not any((tmp_path / "docs").iterdir())


def test_findings_names_a_damaged_result_json_instead_of_counting_fewer_runs(study, tmp_path, capsys):
    dest = study[1]
    path = next(dest.glob("runs/*/result.json"))
    path.write_text(path.read_text()[:-30])
    rc, _, err = cli(findings.main, capsys, "--results", str(dest.parent), "--out", str(tmp_path / "docs"))
    assert rc == 2 and f"{path} is not valid JSON" in one_error(err, findings.PROG) and not (tmp_path / "docs").exists()


def test_findings_names_a_malformed_manifest(study, tmp_path, capsys):
    dest = study[1]
    (dest / "manifest.json").write_text("{bad\n")
    rc, _, err = cli(findings.main, capsys, "--results", str(dest.parent), "--out", str(tmp_path / "docs"))
    assert rc == 2 and f"{dest / 'manifest.json'} is not valid JSON" in one_error(err, findings.PROG)
    (dest / "manifest.json").write_text(json.dumps({"runs": 2, "planned_runs": "2"}))
    rc, _, err = cli(findings.main, capsys, "--results", str(dest.parent), "--out", str(tmp_path / "docs"))
    assert rc == 2 and "planned_runs is '2', not an integer" in one_error(err, findings.PROG)


@pytest.mark.parametrize(
    "main, args",
    [
        (publish.main, ["SRC", "DEST", "--planned", "abc"]),
        (publish.main, ["SRC"]),
        (publish.main, ["SRC", "DEST", "--planned", "0"]),
        (findings.main, ["--bogus"]),
        (findings.main, ["--results"]),
    ],
)
def test_a_usage_error_is_one_line(main, args, capsys):
    rc, out, err = cli(main, capsys, *args)
    assert rc == 2 and out == "" and one_error(err, publish.PROG if main is publish.main else findings.PROG)


def test_manifest_text_on_the_results_page_cannot_break_out_of_its_markup():
    m = {
        "commands": ["python -m testbed.sweep --note `x` <b>bold</b>", "``tick"],
        "commits": ["<i>" * 5],
        "machines": [{"cpu": {"model": "<script>alert(1)</script> *CPU*"}, "python": "3_1_1"}],
        "learned_files": {"a`b.safetensors": "<img src=x>"},
        "first_run": "[link](x)",
        "last_run": "[link](x)",
    }
    text = findings.made_how(m)
    assert "``python -m testbed.sweep --note `x` <b>bold</b>``" in text and "``` ``tick ```" in text
    assert "&lt;script&gt;alert(1)&lt;/script&gt; \\*CPU\\*, Python 3\\_1\\_1" in text and "\\[link\\](x)" in text
    assert "``a`b.safetensors`` (&lt;img src=x&gt;)" in text and "`<i><i><i><`" in text  # in a code span HTML shows as text
