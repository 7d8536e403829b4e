"""Atomic writes: the whole file or the old one, never a half-written one, and the usual file mode."""

import os
import re

import pytest
import torch
from safetensors.torch import save_file

from reports.io import atomic_path, atomic_write_text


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
