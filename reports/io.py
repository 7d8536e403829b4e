"""Atomic file writes: write to a temporary file in the same folder, then rename."""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path


_UMASK = os.umask(0)
os.umask(_UMASK)


def _tmp_beside(path: Path, suffix: str) -> str:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; finished files get the usual mode
    return tmp


def atomic_write_text(path, text: str) -> None:
    """Write text so that readers see either the old file or the whole new one."""
    path = Path(path)
    tmp = _tmp_beside(path, ".tmp")
    try:
        Path(tmp).write_text(text)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_json(path, data) -> None:
    """JSON with sorted-free, indented layout, written atomically."""
    atomic_write_text(path, json.dumps(data, indent=2) + "\n")


def atomic_savefig(fig, path, **kwargs) -> None:
    """Save a matplotlib figure as PNG atomically."""
    path = Path(path)
    tmp = _tmp_beside(path, ".png")
    try:
        fig.savefig(tmp, format="png", **kwargs)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_save_npz(path, **arrays) -> None:
    """Compressed numpy archive, written atomically."""
    import numpy as np

    path = Path(path)
    tmp = _tmp_beside(path, ".npz")
    try:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
