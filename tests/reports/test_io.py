"""Atomic writes: the whole file or the old one, never a half-written one, and the usual file mode."""

import os
import re

import pytest
import torch
from safetensors.torch import save_file

from core.io import atomic_path, atomic_write_text


def test_finished_files_get_the_usual_mode(tmp_path):
    umask = os.umask(0)
    os.umask(umask)
    with atomic_path(tmp_path / "w.safetensors", ".safetensors") as tmp:
        save_file({"a": torch.zeros(2)}, tmp)  # a writer that may replace the temporary file
    atomic_write_text(tmp_path / "t.txt", "x")
    for name in ("w.safetensors", "t.txt"):
        assert os.stat(tmp_path / name).st_mode & 0o777 == 0o666 & ~umask


def test_a_failed_write_leaves_the_old_file(tmp_path):
    path = tmp_path / "r.json"
    atomic_write_text(path, "old")
    with pytest.raises(RuntimeError), atomic_path(path) as tmp:
        open(tmp, "w").write("half")
        raise RuntimeError("killed")
    assert path.read_text() == "old" and os.listdir(tmp_path) == ["r.json"]


def test_a_markdown_table_keeps_its_columns_when_a_cell_holds_a_pipe():
    from reports.tables import markdown_table

    lines = markdown_table([{"|L_dev| (m)": "0.06 ± 0.08", "note": "a|b"}], ["|L_dev| (m)", "note"]).splitlines()
    cells = [len(re.findall(r"(?<!\\)\|", line)) for line in lines]  # unescaped pipes: the cell borders
    assert cells == [3, 3, 3] and "a\\|b" in lines[2]


def test_published_json_puts_each_innermost_entry_on_one_line_and_parses_to_the_same_data():
    import json

    from core.io import leaves_on_one_line

    alarms = [{"frame": 3, "label": "snal", "score": 0.5}, {"frame": 4, "label": "a\nb", "score": None}]
    data = {"alarms": alarms, "empty": [], "nested": {"p": [1.5, 2]}, "n": 1}
    text = leaves_on_one_line(data)
    assert json.loads(text) == data
    assert '    {"frame": 3, "label": "snal", "score": 0.5},\n' in text and '    {"frame": 4, "label": "a\\nb", "score": null}\n' in text
    assert '"p": [1.5, 2]' in text and json.loads(leaves_on_one_line({"s": ["{", "]"]})) == {"s": ["{", "]"]}  # brackets in strings stay text
