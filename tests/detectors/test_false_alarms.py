"""The false-alarm count reads only whole, unattacked run folders, each once: anything else is one line, exit 2."""

import json

import numpy as np
import pytest

from detectors.false_alarms import PROG, main

RESULT = {"route": "town2/route3", "seed": 0, "route_completion": 50.0, "route_length_m": 2000.0, "attack": {"name": "none"}}


def run_folder(path, result=RESULT, **trace):
    """A run folder with this result.json and trace.npz (by default: 200 frames, no alarm)."""
    path.mkdir()
    (path / "result.json").write_text(json.dumps(result))
    np.savez(path / "trace.npz", **(trace or {"attack_p": np.zeros(200), "frame": np.arange(200)}))
    return path


def error_line(capsys) -> str:
    """The single stderr line of the last call (the test fails on none or several)."""
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1, lines
    return lines[0]


@pytest.mark.parametrize(
    "result, trace, mentions",
    [
        ([1], None, "is not a run's result (a JSON object), got list"),
        ({**RESULT, "route_length_m": "far"}, None, "no valid 'route_length_m'"),
        ({**RESULT, "route_completion": float("nan")}, None, "no valid 'route_completion'"),
        ({k: v for k, v in RESULT.items() if k != "seed"}, None, "no valid 'seed'"),
        ({**RESULT, "attack": "none"}, None, "'attack' and 'spec' must be JSON objects"),
        (RESULT, {"attack_p": np.zeros((200, 2))}, "attack_p must be one float per frame, got float64 of shape (200, 2)"),
        (RESULT, {"attack_p": np.zeros(200, np.int64)}, "attack_p must be one float per frame"),
        (RESULT, {"attack_p": np.zeros(150), "frame": np.arange(200)}, "has 150 values for 200 frames"),
        (RESULT, {"attack_p": np.full(200, 2.0)}, "outside 0..1"),
        (RESULT, {"frame": np.arange(200)}, "drive it with --detector"),
    ],
)
def test_a_run_folder_the_count_cannot_trust_is_one_line_exit_2(tmp_path, capsys, result, trace, mentions):
    folder = run_folder(tmp_path / "run", result, **(trace or {}))
    assert main([str(folder)]) == 2
    line = error_line(capsys)
    assert line.startswith(f"{PROG}: error: {folder}") and mentions in line, line


def test_a_truncated_or_missing_trace_is_one_line_exit_2(tmp_path, capsys):
    folder = run_folder(tmp_path / "run")
    whole = (folder / "trace.npz").read_bytes()
    (folder / "trace.npz").write_bytes(whole[: len(whole) // 2])
    assert main([str(folder)]) == 2 and "is not a finished run folder" in error_line(capsys)
    np.save(folder / "trace.npy", np.zeros(3))
    (folder / "trace.npy").rename(folder / "trace.npz")  # one array, not an archive of columns
    assert main([str(folder)]) == 2 and "a single array, not a trace" in error_line(capsys)
    (folder / "trace.npz").unlink()
    assert main([str(folder)]) == 2 and "is not a finished run folder" in error_line(capsys)


def test_the_same_run_given_twice_is_refused_whatever_path_names_it(tmp_path, capsys):
    """Its km and alarms would count twice: the same folder, a link to it, or another folder linking its result."""
    p = np.zeros(200)
    p[[10, 12]] = 0.9995  # one alarm onset
    folder = run_folder(tmp_path / "run", attack_p=p)
    (tmp_path / "link").symlink_to(folder)
    other = tmp_path / "other"
    other.mkdir()
    (other / "result.json").symlink_to(folder / "result.json")
    (other / "trace.npz").symlink_to(folder / "trace.npz")
    for again in (str(folder), f"{tmp_path}/./run/", str(tmp_path / "link"), str(other)):
        assert main([str(folder), again]) == 2
        line = error_line(capsys)
        assert f"is the run {folder} again" in line and "each run counts once" in line, line
    second = run_folder(tmp_path / "second", attack_p=p)  # another run with the same numbers counts, once
    assert main([str(folder), str(second)]) == 0
    assert "2 alarm onsets over 2.00 km: 1.000 per km" in capsys.readouterr().out
